"""SpiRobEnv: reset(spec) / step(torques) -> Observation on the MuJoCo SpiRob world.

Commands are absolute motor torques [N m] of the two tendon drives (channel 0 = left tendon, which
curls the body to +y / the image's left; channel 1 = right), each held for ``params.control_dt``
(0.1 s, 10 Hz) over ``params.substeps`` physics steps of ``params.timestep`` (2 ms).

With ``render=False`` the renderer is never created or touched, so rollouts for experts and
evaluation run at physics speed. Compiled models are cached per scene geometry (``builder``), so
``reset`` on a new condition with an already-seen layout costs only an ``mj_resetData``.
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

from dataclasses import dataclass, field  # noqa: E402
from typing import Callable  # noqa: E402

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from spirob.builder import BuiltScene, build  # noqa: E402
from spirob.camera import Projector, RenderStyle  # noqa: E402
from spirob.model import SpiRobParams  # noqa: E402
from spirob.scene import SceneSpec  # noqa: E402
from spirob.state import BodyState  # noqa: E402

#: Fractions of the body length where the 4 VSP anchors sit (the last one is the tip).
ANCHOR_FRACTIONS = (0.25, 0.5, 0.75, 1.0)


@dataclass(frozen=True)
class Observation:
    """What a policy (image, tendon lengths) and its VSP supervision (anchors) see at one step."""

    image: np.ndarray | None  # (H, W, 3) uint8, None when the env does not render
    tendon_lengths: np.ndarray  # (2,) float32, m: left, right
    anchors: np.ndarray  # (4, 2) float32 normalised image coords (u right, v down)
    backbone: np.ndarray  # (L+1, 2) float64 table frame, m
    time: float
    step: int


@dataclass(frozen=True)
class RobotContact:
    """One robot-object contact point."""

    link: int  # robot unit index (0 = base)
    object: int  # index into spec.objects
    position: np.ndarray  # (3,) table frame, m
    normal_force: float  # N


@dataclass(frozen=True)
class Snapshot:
    """Full physics state of a rollout branch (restore with ``env.restore``)."""

    key: str  # model identity; a snapshot only restores into the same scene geometry
    state: np.ndarray
    step_count: int
    spec: SceneSpec


class SpiRobEnv:
    """The simulated SpiRob on a table with the objects of a ``SceneSpec``."""

    def __init__(
        self,
        params: SpiRobParams | None = None,
        render: bool = True,
        image_size: int = 256,
        style: RenderStyle | None = None,
        scene_transform: Callable[[str], str] | None = None,
    ) -> None:
        self.params = (params or SpiRobParams()).validate()
        self.scene_transform = scene_transform
        self.style = (style or RenderStyle()).validate()
        if not isinstance(image_size, int) or not 16 <= image_size <= 1024:
            raise ValueError(f"image_size: must be an integer in [16, 1024], got {image_size!r}")
        self.render_enabled = bool(render)
        self.image_size = image_size
        self.command_low = np.full(2, self.params.torque_min, dtype=np.float64)
        self.command_high = np.full(2, self.params.torque_max, dtype=np.float64)
        self.spec: SceneSpec | None = None
        self.model: mujoco.MjModel | None = None
        self.data: mujoco.MjData | None = None
        self.step_count = 0
        self._built: BuiltScene | None = None
        self._renderer: mujoco.Renderer | None = None
        self._renderer_key: str | None = None
        self._projector: Projector | None = None
        self._rng = np.random.default_rng(self.style.seed)
        self._state_spec = mujoco.mjtState.mjSTATE_INTEGRATION
        L = self.params.link_lengths()
        self._arc = np.concatenate([[0.0], np.cumsum(L)])
        self._half_widths = self.params.link_widths() / 2

    # ----- properties ------------------------------------------------------------------------
    @property
    def time(self) -> float:
        return 0.0 if self.data is None else float(self.data.time)

    @property
    def n_joints(self) -> int:
        return self.params.n_joints

    def _need(self) -> None:
        if self.data is None:
            raise RuntimeError("SpiRobEnv: call reset(spec) first")

    # ----- reset / step ----------------------------------------------------------------------
    def reset(self, spec: SceneSpec) -> Observation:
        """Build (or reuse) the scene's model and put the body in ``spec.robot.reset_joints``."""
        if not isinstance(spec, SceneSpec):
            raise TypeError(f"reset: expected a SceneSpec, got {type(spec).__name__}")
        spec.validate()
        q0 = self._reset_joints(spec)
        built = build(spec, self.params, self.style, self.scene_transform)
        if self._built is None or built.key != self._built.key:
            self._built = built
            self.model = built.model
            self.data = mujoco.MjData(self.model)
            self._projector = None
        assert self.model is not None and self.data is not None
        mujoco.mj_resetData(self.model, self.data)
        self.data.qpos[self._built.index.joint_qpos] = q0
        mujoco.mj_forward(self.model, self.data)
        self.spec = spec
        self.step_count = 0
        return self._observe()

    def _reset_joints(self, spec: SceneSpec) -> np.ndarray:
        q = np.asarray(spec.robot.reset_joints, dtype=float)
        J = self.params.n_joints
        if q.size == 0:
            return np.zeros(J)
        if q.shape != (J,):
            raise ValueError(f"robot.reset_joints: needs {J} joint angles (or none), got {q.size}")
        lim = self.params.joint_limit
        bad = np.nonzero(np.abs(q) > lim + 1e-9)[0]
        if bad.size:
            i = int(bad[0])
            raise ValueError(
                f"robot.reset_joints[{i}]: {q[i]:.4f} rad exceeds the model's joint limit {lim:.4f} rad"
            )
        return q

    def validate_command(self, command: np.ndarray) -> np.ndarray:
        """(2,) float torques within [command_low, command_high]; raises ValueError naming the channel."""
        u = np.asarray(command, dtype=np.float64)
        if u.shape != (2,):
            raise ValueError(f"command: expected shape (2,) (left, right torque), got {u.shape}")
        for k, name in enumerate(("left", "right")):
            if not np.isfinite(u[k]):
                raise ValueError(f"command[{k}] ({name}): must be finite, got {u[k]}")
            if not self.command_low[k] - 1e-9 <= u[k] <= self.command_high[k] + 1e-9:
                raise ValueError(
                    f"command[{k}] ({name}): torque {u[k]:.6g} N m outside "
                    f"[{self.command_low[k]:.6g}, {self.command_high[k]:.6g}]"
                )
        return np.clip(u, self.command_low, self.command_high)

    def step(self, command: np.ndarray) -> Observation:
        """Hold the torques for one control period (0.1 s) and observe."""
        self._need()
        u = self.validate_command(command)
        self.data.ctrl[self._built.index.actuators] = u
        mujoco.mj_step(self.model, self.data, nstep=self.params.substeps)
        self.step_count += 1
        return self._observe()

    # ----- state -----------------------------------------------------------------------------
    def backbone(self) -> np.ndarray:
        """(L+1, 2) centre-line points: each unit's base joint, then the tip (table frame)."""
        self._need()
        idx = self._built.index
        pts = np.empty((len(idx.unit_bodies) + 1, 2))
        pts[:-1] = self.data.xpos[idx.unit_bodies, :2]
        pts[-1] = self.data.site_xpos[idx.tip_site, :2]
        return pts

    def joint_angles(self) -> np.ndarray:
        self._need()
        return self.data.qpos[self._built.index.joint_qpos].copy()

    def tendon_lengths(self) -> np.ndarray:
        self._need()
        return self.data.ten_length[self._built.index.tendons].astype(np.float32)

    def anchor_points(self) -> np.ndarray:
        """(4, 2) table points at ANCHOR_FRACTIONS of the arc length along the backbone."""
        bb = self.backbone()
        s = np.asarray(ANCHOR_FRACTIONS) * self._arc[-1]
        return np.stack([np.interp(s, self._arc, bb[:, 0]), np.interp(s, self._arc, bb[:, 1])], axis=1)

    def contacts(self) -> list[RobotContact]:
        """Robot-object contacts now (the only contacts the world has: distractors never touch)."""
        self._need()
        idx = self._built.index
        out: list[RobotContact] = []
        f6 = np.zeros(6)
        for c in range(self.data.ncon):
            con = self.data.contact[c]
            g1, g2 = con.geom1, con.geom2
            link, obj = idx.geom_link[g1], idx.geom_object[g2]
            if link < 0:
                link, obj = idx.geom_link[g2], idx.geom_object[g1]
            if link < 0 or obj < 0:
                continue
            mujoco.mj_contactForce(self.model, self.data, c, f6)
            out.append(RobotContact(int(link), int(obj), np.array(con.pos), float(abs(f6[0]))))
        return out

    def body_state(self) -> BodyState:
        """Geometry for success checks: backbone, half-widths, per-link target contacts, joints."""
        self._need()
        n = self.params.n_links
        touching = np.zeros(n, dtype=bool)
        target = None if self.spec is None else self.spec.target_index
        if target is not None:
            for c in self.contacts():
                if c.object == target:
                    touching[c.link] = True
        return BodyState(
            backbone=self.backbone(),
            link_half_widths=self._half_widths.copy(),
            target_contacts=touching,
            joint_angles=self.joint_angles(),
        )

    def object_poses(self) -> np.ndarray:
        """(n_objects, 3) x, y, yaw of every object now (anchored ones never change)."""
        self._need()
        idx = self._built.index
        out = np.zeros((len(idx.object_bodies), 3))
        for k, b in enumerate(idx.object_bodies):
            out[k, :2] = self.data.xpos[b, :2]
            m = self.data.xmat[b].reshape(3, 3)
            out[k, 2] = np.arctan2(m[1, 0], m[0, 0])
        return out

    # ----- snapshots -------------------------------------------------------------------------
    def snapshot(self) -> Snapshot:
        self._need()
        size = mujoco.mj_stateSize(self.model, self._state_spec)
        state = np.empty(size)
        mujoco.mj_getState(self.model, self.data, state, self._state_spec)
        return Snapshot(self._built.key, state, self.step_count, self.spec)

    def restore(self, snap: Snapshot) -> None:
        self._need()
        if snap.key != self._built.key:
            raise ValueError("restore: the snapshot was taken in a different scene; reset(snap.spec) first")
        mujoco.mj_setState(self.model, self.data, snap.state, self._state_spec)
        mujoco.mj_forward(self.model, self.data)
        self.step_count = snap.step_count
        self.spec = snap.spec

    # ----- camera ----------------------------------------------------------------------------
    @property
    def projector(self) -> Projector:
        self._need()
        if self._projector is None:
            self._projector = Projector.from_mujoco(self.model, self.data, "top", 1.0)
        return self._projector

    def project(self, points_xy: np.ndarray, z: float | np.ndarray = 0.0) -> np.ndarray:
        """Table points (N, 2) at height z -> normalised image coords (N, 2) of the rendered frame."""
        return self.projector.project(points_xy, z=z)

    def unproject(self, uv: np.ndarray, z: float = 0.0) -> np.ndarray:
        """Normalised image coords (N, 2) -> table points (N, 2) on the plane at height z."""
        return self.projector.unproject(uv, z=z)

    def anchor_heights(self) -> np.ndarray:
        """(4,) z of the body's top surface at the anchors: what the camera sees there."""
        s = np.asarray(ANCHOR_FRACTIONS) * self._arc[-1]
        idx = np.clip(np.searchsorted(self._arc, s, side="right") - 1, 0, self.params.n_links - 1)
        return self.params.table_clearance + self.params.link_thicknesses()[idx]

    def marker_height(self) -> float:
        """z at which ``render(markers=...)`` draws its discs (just above the whole body)."""
        return self.params.table_clearance + float(self.params.link_thicknesses().max()) + 0.001

    def render(self, markers: np.ndarray | None = None, marker_rgba=(1.0, 0.0, 1.0, 1.0),
               marker_radius: float = 0.004) -> np.ndarray:
        """(H, W, 3) uint8 top-down frame; ``markers`` (N, 2) table points drawn as flat discs."""
        self._need()
        if not self.render_enabled:
            raise RuntimeError("render: this SpiRobEnv was created with render=False")
        if self._renderer is None or self._renderer_key != self._built.key:
            if self._renderer is not None:
                self._renderer.close()
            # the offscreen buffer is cleared whole every frame: size it to the image, not larger
            self.model.vis.global_.offwidth = self.image_size
            self.model.vis.global_.offheight = self.image_size
            self._renderer = mujoco.Renderer(self.model, self.image_size, self.image_size)
            self._scene_option = mujoco.MjvOption()
            self._scene_option.flags[mujoco.mjtVisFlag.mjVIS_TENDON] = self.style.robot.show_tendons
            flags = self._renderer.scene.flags
            flags[mujoco.mjtRndFlag.mjRND_SHADOW] = False
            flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = False
            flags[mujoco.mjtRndFlag.mjRND_SKYBOX] = False
            self._renderer_key = self._built.key
        r = self._renderer
        r.update_scene(self.data, camera="top", scene_option=self._scene_option)
        if markers is not None:
            z = self.marker_height()
            for x, y in np.asarray(markers, dtype=float).reshape(-1, 2):
                scn = r.scene
                if scn.ngeom >= scn.maxgeom:
                    break
                mujoco.mjv_initGeom(
                    scn.geoms[scn.ngeom], mujoco.mjtGeom.mjGEOM_CYLINDER,
                    np.array([marker_radius, marker_radius, 0.0005]), np.array([x, y, z]),
                    np.eye(3).ravel(), np.asarray(marker_rgba, dtype=np.float32),
                )
                scn.geoms[scn.ngeom].emission = 1.0
                scn.ngeom += 1
        img = r.render()
        st = self.style
        if st.brightness != 1.0 or st.noise_std > 0:
            f = img.astype(np.float32) * st.brightness
            if st.noise_std > 0:
                f += self._rng.normal(0.0, st.noise_std, f.shape).astype(np.float32)
            img = np.clip(f, 0, 255).astype(np.uint8)
        return img

    def _observe(self) -> Observation:
        return Observation(
            image=self.render() if self.render_enabled else None,
            tendon_lengths=self.tendon_lengths(),
            anchors=self.project(self.anchor_points(), z=self.anchor_heights()).astype(np.float32),
            backbone=self.backbone(),
            time=self.time,
            step=self.step_count,
        )

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def __del__(self) -> None:  # the GL context must be released before interpreter teardown
        try:
            self.close()
        except Exception:
            pass
