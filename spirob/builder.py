"""SceneSpec (+ SpiRobParams, RenderStyle) -> MJCF -> compiled MjModel, deterministically.

The XML is a pure function of the spec's geometry (robot base pose, objects), the parameters and
the look; the instruction, task, condition id and reset joints do not enter it, so every condition
that shares a layout shares a compiled model. Compiled models are cached by the XML text (an LRU of
``CACHE_SIZE`` models); callers must treat a cached ``MjModel`` as read-only.
"""

from __future__ import annotations

import hashlib
import os
from collections import OrderedDict
from dataclasses import dataclass
from typing import Callable

os.environ.setdefault("MUJOCO_GL", "egl")  # headless rendering; must precede the mujoco import

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from spirob.camera import RenderStyle, camera_xml  # noqa: E402
from spirob.model import RobotLook, SpiRobParams, robot_xml  # noqa: E402
from spirob.objects import ObjectGeoms, object_xml  # noqa: E402
from spirob.scene import SceneSpec  # noqa: E402

CACHE_SIZE = 64
IND = "  "


def _rgb(c) -> str:
    return " ".join(f"{v:.6g}" for v in c)


def scene_xml(
    spec: SceneSpec | None,
    params: SpiRobParams | None = None,
    style: RenderStyle | None = None,
    look: RobotLook | None = None,
) -> str:
    """The whole scene as MJCF text (``spec=None``: the robot alone at the origin)."""
    p = (params or SpiRobParams()).validate()
    st = (style or RenderStyle()).validate()
    look = look or st.robot
    base = (0.0, 0.0, 0.0) if spec is None else (spec.robot.base_x, spec.robot.base_y, spec.robot.base_yaw)
    r_assets, r_world, r_tendons, r_acts = robot_xml(p, base, look, indent=IND)
    o_assets: list[str] = []
    o_world: list[str] = []
    for k, obj in enumerate(() if spec is None else spec.objects):
        a, w, _ = object_xml(
            obj, k, st.colour(obj.colour), st.object_specular, p.friction,
            p.object_slide_damping, p.object_spin_damping, p.object_density, indent=IND,
        )
        o_assets += a
        o_world += w
    cam = st.camera
    table_half = cam.extent * 1.5
    if st.table_checker:
        tex = (f'<texture name="table_tex" type="2d" builtin="checker" rgb1="{_rgb(st.table_rgb)}" '
               f'rgb2="{_rgb(st.table_checker_rgb)}" width="256" height="256"/>')
        table_mat = '<material name="table" texture="table_tex" texrepeat="20 20" reflectance="0" specular="0" shininess="0"/>'
    else:
        tex = ""
        table_mat = f'<material name="table" rgba="{_rgb(st.table_rgb)} 1" reflectance="0" specular="0" shininess="0"/>'
    d = np.asarray(st.light_dir, dtype=float)
    d = d / np.linalg.norm(d)
    lines = [
        '<mujoco model="spirob_scene">',
        f'{IND}<compiler angle="radian" autolimits="true"/>',
        f'{IND}<option timestep="{p.timestep:.6g}" gravity="0 0 0" integrator="{p.integrator}" cone="pyramidal"/>',
        f'{IND}<visual>',
        f'{IND * 2}<global offwidth="256" offheight="256"/>',
        f'{IND * 2}<quality shadowsize="0" offsamples="0"/>',
        f'{IND * 2}<headlight ambient="{_rgb(st.ambient)}" diffuse="{_rgb(st.headlight)}" specular="0 0 0"/>',
        f'{IND * 2}<rgba haze="{_rgb(st.background_rgb)} 1"/>',
        f'{IND}</visual>',
        f'{IND}<asset>',
    ]
    if tex:
        lines.append(IND * 2 + tex)
    lines.append(IND * 2 + table_mat)
    lines += [IND * 2 + a for a in r_assets + o_assets]
    lines += [f'{IND}</asset>', f'{IND}<worldbody>']
    lines.append(
        f'{IND * 2}<light name="sun" directional="true" castshadow="false" dir="{_rgb(d)}" '
        f'pos="0 0 2" diffuse="{_rgb(st.light_diffuse)}" specular="0.1 0.1 0.1"/>'
    )
    lines.append(f'{IND * 2}{camera_xml(cam)}')
    lines.append(
        f'{IND * 2}<geom name="table" type="plane" size="{table_half:.6g} {table_half:.6g} {table_half:.6g}" '
        f'pos="{cam.centre_x:.6g} {cam.centre_y:.6g} 0" material="table" contype="0" conaffinity="0" group="1"/>'
    )
    lines += [IND * 2 + w for w in r_world + o_world]
    lines += [f'{IND}</worldbody>', f'{IND}<tendon>']
    lines += [IND * 2 + t for t in r_tendons]
    lines += [f'{IND}</tendon>', f'{IND}<actuator>']
    lines += [IND * 2 + a for a in r_acts]
    lines += [f'{IND}</actuator>', "</mujoco>", ""]
    return "\n".join(lines)


@dataclass(frozen=True)
class SceneIndex:
    """MuJoCo ids the environment reads every step (resolved once per compiled model)."""

    joint_qpos: np.ndarray  # (J,) qpos addresses of the hinges j0..j{J-1}
    joint_dof: np.ndarray  # (J,) dof addresses
    unit_bodies: np.ndarray  # (L,) body ids unit0..unit{L-1}
    unit_geoms: np.ndarray  # (L,) geom ids
    tip_site: int
    tendons: np.ndarray  # (2,) left, right
    actuators: np.ndarray  # (2,) left, right
    geom_link: np.ndarray  # (ngeom,) link index of a robot geom, else -1
    geom_object: np.ndarray  # (ngeom,) object index of an object geom, else -1
    object_bodies: np.ndarray  # (n_objects,)
    objects: tuple[ObjectGeoms, ...]


def _id(model: mujoco.MjModel, kind: mujoco.mjtObj, name: str) -> int:
    i = mujoco.mj_name2id(model, kind, name)
    if i < 0:
        raise RuntimeError(f"built model lacks {kind.name} {name!r}")
    return i


def index_model(model: mujoco.MjModel, n_links: int, n_objects: int) -> SceneIndex:
    O = mujoco.mjtObj
    joints = [_id(model, O.mjOBJ_JOINT, f"j{j}") for j in range(n_links - 1)]
    bodies = [_id(model, O.mjOBJ_BODY, f"unit{i}") for i in range(n_links)]
    geoms = [_id(model, O.mjOBJ_GEOM, f"unit{i}") for i in range(n_links)]
    geom_link = np.full(model.ngeom, -1, dtype=np.int32)
    geom_link[geoms] = np.arange(n_links)
    geom_object = np.full(model.ngeom, -1, dtype=np.int32)
    obj_bodies, objs = [], []
    for k in range(n_objects):
        b = _id(model, O.mjOBJ_BODY, f"obj{k}")
        obj_bodies.append(b)
        gids = np.nonzero(model.geom_bodyid == b)[0]
        geom_object[gids] = k
        objs.append(ObjectGeoms(k, f"obj{k}", tuple(model.geom(int(g)).name for g in gids)))
    return SceneIndex(
        joint_qpos=np.array([model.jnt_qposadr[j] for j in joints], dtype=np.int32),
        joint_dof=np.array([model.jnt_dofadr[j] for j in joints], dtype=np.int32),
        unit_bodies=np.array(bodies, dtype=np.int32),
        unit_geoms=np.array(geoms, dtype=np.int32),
        tip_site=_id(model, O.mjOBJ_SITE, "tip"),
        tendons=np.array([_id(model, O.mjOBJ_TENDON, n) for n in ("left", "right")], dtype=np.int32),
        actuators=np.array([_id(model, O.mjOBJ_ACTUATOR, n) for n in ("left", "right")], dtype=np.int32),
        geom_link=geom_link,
        geom_object=geom_object,
        object_bodies=np.array(obj_bodies, dtype=np.int32),
        objects=tuple(objs),
    )


@dataclass(frozen=True)
class BuiltScene:
    model: mujoco.MjModel
    index: SceneIndex
    xml: str
    key: str  # sha1 of the XML: equal keys = identical geometry and look


_CACHE: "OrderedDict[str, tuple[mujoco.MjModel, SceneIndex]]" = OrderedDict()


def build(
    spec: SceneSpec | None,
    params: SpiRobParams | None = None,
    style: RenderStyle | None = None,
    transform: Callable[[str], str] | None = None,
) -> BuiltScene:
    """Compile (or fetch from the cache) the model of a scene.

    ``transform`` edits the MJCF text before compiling (a physical twin adds its own camera and a
    calibration board this way); the cache key is the text that was compiled.
    """
    p = params or SpiRobParams()
    xml = scene_xml(spec, p, style)
    if transform is not None:
        xml = transform(xml)
    key = hashlib.sha1(xml.encode()).hexdigest()
    hit = _CACHE.get(key)
    if hit is None:
        try:
            model = mujoco.MjModel.from_xml_string(xml)
        except ValueError as exc:  # a malformed scene is a bug here, not user input: show the XML
            raise RuntimeError(f"MuJoCo rejected the generated scene XML: {exc}") from exc
        hit = (model, index_model(model, p.n_links, 0 if spec is None else len(spec.objects)))
        _CACHE[key] = hit
        while len(_CACHE) > CACHE_SIZE:
            _CACHE.popitem(last=False)
    else:
        _CACHE.move_to_end(key)
    return BuiltScene(hit[0], hit[1], xml, key)


def clear_cache() -> None:
    _CACHE.clear()
