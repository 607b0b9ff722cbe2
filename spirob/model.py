"""Parametric planar SpiRob: logarithmic-spiral parameters -> a readable MJCF string.

The body is a chain of ``n_links`` rigid units in the table plane joined by ``n_links - 1`` hinge
joints about +z. Unit ``i`` is unit 0 scaled by ``q**i`` with the spiral taper
``q = exp(-b * dtheta)`` (the log spiral r = a e^{b theta} sampled every ``dtheta``), so lengths,
widths, site offsets and thicknesses shrink from base to tip; masses shrink like ``q**3i``.

Actuation: two spatial tendons run along the left (+y) and right (-y) edges through two sites per
unit, from the base unit to the tip unit. Each is pulled by a torque motor on a spool of radius
``spool_radius``: tendon tension = torque / spool_radius, pull only (the control range starts at
zero). The joint torque a tendon tension F makes at joint i is about F * d_i (d_i = site offset,
proportional to q**i); the joint stiffness scales like q**(2i) (as in the Open-Spiral-Robots
generator), so the bend F d_i / k_i grows like q**-i towards the tip: one tendon curls the body from
the tip into a spiral, each joint stopping at its wedge-closing limit (``joint_limit_deg``, by
default the segment angle, as the real units' gaps close). With zero torque the springs hold it
straight. Both tendons together cancel their bending moments; the co-contracted body stays straight
and tendon friction makes it resist bending (this rigid-hinge model has no axial retraction).

Gravity is off: the body lies on the table and only moves in the plane (the table's vertical
support carries no physics here, as in the reference generator). Table frame: x forward from the
base, y to the left, z up; metres, radians, kilograms, seconds.

Defaults (see ``spirob/README.md`` for the reasoning): b = 0.20, dtheta = 25 deg (q = 0.9164),
base unit 40 mm long and 36 mm wide, body length 0.425 m, tip unit 4.9 mm x 4.4 mm; spool radius
8 mm, torque range 0 .. 0.16 N m (tendon tension up to 20 N).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from typing import Any

import numpy as np

N_LINKS_DEFAULT = 25


class ParamsError(ValueError):
    """An invalid ``SpiRobParams`` field; the message names the field."""


@dataclass(frozen=True)
class SpiRobParams:
    """Every physical parameter of the simulated SpiRob (a physical twin overrides some of them)."""

    # --- geometry (logarithmic spiral) ---
    n_links: int = N_LINKS_DEFAULT  # rigid units; joints = n_links - 1
    spiral_b: float = 0.20  # log-spiral growth rate b in r = a e^{b theta}
    dtheta_deg: float = 25.0  # segment angle per unit, degrees
    base_length: float = 0.040  # unit 0 length along the backbone, m
    width_ratio: float = 0.90  # unit width / unit length
    thickness_ratio: float = 0.60  # unit thickness (z) / unit width
    min_thickness: float = 0.004  # thin tip units are at least this thick, m
    gap_ratio: float = 0.06  # visual/collision gap between units / unit length
    table_clearance: float = 0.001  # gap between the table and the body's underside, m
    # --- tendon routing ---
    site_offset_ratio: float = 0.85  # tendon lateral offset / unit half-width (moment arm)
    site_axial_ratio: float = 0.12  # site distance from each unit end / unit length (2 sites/unit)
    sites_per_link: int = 1  # 1: one tendon hole mid-unit (fast); 2: entry+exit, as the reference
    tendon_frictionloss: float = 0.02  # N, dry friction of each tendon in its channels
    tendon_damping: float = 0.0  # N s/m along each tendon
    tendon_width: float = 0.0008  # m, rendering only
    # --- joints ---
    joint_limit_deg: float | None = None  # per-joint bend limit; None = dtheta_deg (gap closes)
    base_stiffness: float = 0.50  # N m/rad at joint 0
    stiffness_exponent: float = 2.0  # k_i = k_0 q^(exponent*i)
    base_damping: float = 0.012  # N m s/rad at joint 0
    damping_exponent: float = 1.0  # c_i = c_0 q^(exponent*i)
    base_armature: float = 2.0e-5  # kg m^2 at joint 0 (reflected inertia, helps stability)
    armature_exponent: float = 1.0  # slower than mass (q^3..5) so the light tip stays stable at 2 ms
    joint_frictionloss: float = 0.0  # N m at every joint
    limit_solref: tuple[float, float] = (0.004, 1.0)  # stiff joint stops (the wedge gaps closing)
    limit_solimp: tuple[float, float, float] = (0.95, 0.99, 0.001)
    # --- mass and contact ---
    density: float = 1150.0  # kg/m^3 (TPU / nylon print)
    friction: float = 0.6  # sliding friction robot-object
    contact_solref: tuple[float, float] = (0.004, 1.0)
    contact_solimp: tuple[float, float, float] = (0.9, 0.95, 0.001)
    self_collision: bool = False  # non-adjacent units collide with each other
    # --- actuation ---
    spool_radius: float = 0.008  # m; tendon tension = torque / spool_radius
    torque_min: float = 0.0  # N m (pull only)
    torque_max: float = 0.15  # N m per drive
    # --- time ---
    timestep: float = 0.002  # s physics step (<= 2 ms)
    control_dt: float = 0.1  # s each command is held (10 Hz)
    integrator: str = "implicitfast"
    # --- unanchored objects slide on the table with these planar losses ---
    object_slide_damping: float = 2.0  # N s/m
    object_spin_damping: float = 0.002  # N m s/rad
    object_density: float = 600.0  # kg/m^3

    # ----- derived -----
    @property
    def n_joints(self) -> int:
        return self.n_links - 1

    @property
    def taper(self) -> float:
        """q = e^{-b dtheta}: each unit is the previous one scaled by q."""
        return math.exp(-self.spiral_b * math.radians(self.dtheta_deg))

    @property
    def joint_limit(self) -> float:
        """Per-joint bend limit, rad."""
        deg = self.dtheta_deg if self.joint_limit_deg is None else self.joint_limit_deg
        return math.radians(deg)

    def scales(self) -> np.ndarray:
        return self.taper ** np.arange(self.n_links)

    def link_lengths(self) -> np.ndarray:
        return self.base_length * self.scales()

    def link_widths(self) -> np.ndarray:
        return self.link_lengths() * self.width_ratio

    def link_thicknesses(self) -> np.ndarray:
        return np.maximum(self.link_widths() * self.thickness_ratio, self.min_thickness)

    @property
    def body_length(self) -> float:
        return float(self.link_lengths().sum())

    @property
    def substeps(self) -> int:
        return int(round(self.control_dt / self.timestep))

    @property
    def tendon_tension_max(self) -> float:
        return self.torque_max / self.spool_radius

    def stiffness(self) -> np.ndarray:
        """(n_joints,) joint stiffness, N m/rad; joint j sits at the base of unit j+1."""
        q = self.scales()[1:] / self.taper  # q^j for joint j
        return self.base_stiffness * q ** self.stiffness_exponent

    def damping(self) -> np.ndarray:
        q = self.scales()[1:] / self.taper
        return self.base_damping * q ** self.damping_exponent

    def armature(self) -> np.ndarray:
        q = self.scales()[1:] / self.taper
        return self.base_armature * q ** self.armature_exponent

    def validate(self) -> "SpiRobParams":
        """Raise ``ParamsError`` naming the first bad field; returns self."""
        positive = [
            "spiral_b", "dtheta_deg", "base_length", "width_ratio", "thickness_ratio",
            "min_thickness", "site_offset_ratio", "base_stiffness", "density", "spool_radius",
            "torque_max", "timestep", "control_dt", "tendon_width", "friction", "object_density",
        ]
        for f in fields(self):
            value = getattr(self, f.name)
            vals = value if isinstance(value, tuple) else (value,)
            for v in vals:
                if isinstance(v, float) and not math.isfinite(v):
                    raise ParamsError(f"SpiRobParams.{f.name}: must be finite, got {value!r}")
        for name in positive:
            if not getattr(self, name) > 0:
                raise ParamsError(f"SpiRobParams.{name}: must be > 0, got {getattr(self, name)!r}")
        nonneg = ["gap_ratio", "table_clearance", "tendon_frictionloss", "tendon_damping",
                  "base_damping", "base_armature", "joint_frictionloss", "torque_min",
                  "object_slide_damping", "object_spin_damping"]
        for name in nonneg:
            if getattr(self, name) < 0:
                raise ParamsError(f"SpiRobParams.{name}: must be >= 0, got {getattr(self, name)!r}")
        if not isinstance(self.n_links, int) or self.n_links < 2:
            raise ParamsError(f"SpiRobParams.n_links: must be an integer >= 2, got {self.n_links!r}")
        if not self.spiral_b * math.radians(self.dtheta_deg) < 1.0:
            raise ParamsError("SpiRobParams.spiral_b: taper b*dtheta must be < 1 rad")
        if not 0 < self.site_offset_ratio <= 1:
            raise ParamsError(f"SpiRobParams.site_offset_ratio: must be in (0, 1], got {self.site_offset_ratio}")
        if self.sites_per_link not in (1, 2):
            raise ParamsError(f"SpiRobParams.sites_per_link: must be 1 or 2, got {self.sites_per_link!r}")
        if not 0 <= self.site_axial_ratio < 0.5:
            raise ParamsError(f"SpiRobParams.site_axial_ratio: must be in [0, 0.5), got {self.site_axial_ratio}")
        if not self.gap_ratio < 0.5:
            raise ParamsError(f"SpiRobParams.gap_ratio: must be < 0.5, got {self.gap_ratio}")
        if self.joint_limit_deg is not None and not 0 < self.joint_limit_deg < 90:
            raise ParamsError(f"SpiRobParams.joint_limit_deg: must be in (0, 90), got {self.joint_limit_deg}")
        if self.torque_max <= self.torque_min:
            raise ParamsError("SpiRobParams.torque_max: must exceed torque_min")
        if self.timestep > 0.002 + 1e-12:
            raise ParamsError(f"SpiRobParams.timestep: must be <= 0.002 s, got {self.timestep}")
        ratio = self.control_dt / self.timestep
        if abs(ratio - round(ratio)) > 1e-6:
            raise ParamsError("SpiRobParams.control_dt: must be a whole number of timesteps")
        if self.integrator not in ("Euler", "implicit", "implicitfast", "RK4"):
            raise ParamsError(f"SpiRobParams.integrator: unknown integrator {self.integrator!r}")
        if len(self.limit_solref) != 2 or len(self.limit_solimp) != 3:
            raise ParamsError("SpiRobParams.limit_solref/solimp: need 2 and 3 numbers")
        if len(self.contact_solref) != 2 or len(self.contact_solimp) != 3:
            raise ParamsError("SpiRobParams.contact_solref/solimp: need 2 and 3 numbers")
        return self

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "SpiRobParams":
        names = {f.name for f in fields(cls)}
        for key in data:
            if key not in names:
                raise ParamsError(f"SpiRobParams.{key}: unknown parameter")
        kw = {k: tuple(v) if isinstance(v, list) else v for k, v in data.items()}
        return cls(**kw).validate()


def _f(x: float) -> str:
    """Compact, deterministic number formatting for the XML."""
    s = f"{x:.6g}"
    return "0" if s in ("-0", "0") else s


def _v(*xs: float) -> str:
    return " ".join(_f(x) for x in xs)


def trapezoid_vertices(l0: float, w0: float, w1: float, thick: float, z0: float) -> list[float]:
    """8 vertices of a prism whose footprint tapers from width w0 (x=0) to w1 (x=l0)."""
    pts = []
    for z in (z0, z0 + thick):
        pts += [(0.0, -w0 / 2, z), (0.0, w0 / 2, z), (l0, w1 / 2, z), (l0, -w1 / 2, z)]
    return [c for p in pts for c in p]


@dataclass(frozen=True)
class RobotLook:
    """Colours of the robot in the render (a slice of ``camera.RenderStyle``)."""

    body_rgba: tuple[float, float, float, float] = (0.93, 0.93, 0.90, 1.0)
    tip_rgba: tuple[float, float, float, float] = (0.93, 0.93, 0.90, 1.0)
    tendon_rgba: tuple[float, float, float, float] = (0.2, 0.2, 0.2, 1.0)
    mount_rgba: tuple[float, float, float, float] = (0.25, 0.25, 0.28, 1.0)
    show_tendons: bool = False  # they run inside the units on the real robot; off is also faster


ROBOT_CONTYPE = 1  # robot units: bit 0
TARGET_CONAFFINITY = 1  # target objects accept bit 0 (robot) only


def robot_xml(
    p: SpiRobParams,
    base_pose: tuple[float, float, float] = (0.0, 0.0, 0.0),
    look: RobotLook = RobotLook(),
    indent: str = "    ",
) -> tuple[list[str], list[str], list[str], list[str]]:
    """MJCF fragments (assets, worldbody, tendons, actuators) of the robot, one line each."""
    p.validate()
    L, W, T = p.link_lengths(), p.link_widths(), p.link_thicknesses()
    n = p.n_links
    stiff, damp, arm = p.stiffness(), p.damping(), p.armature()
    lim = p.joint_limit
    con = 1 if p.self_collision else 0
    assets, world, tendons, actuators = [], [], [], []
    assets.append(f'<material name="spirob_body" rgba="{_v(*look.body_rgba)}" specular="0.1" shininess="0.2"/>')
    assets.append(f'<material name="spirob_tip" rgba="{_v(*look.tip_rgba)}" specular="0.1" shininess="0.2"/>')
    assets.append(f'<material name="spirob_mount" rgba="{_v(*look.mount_rgba)}"/>')
    for i in range(n):
        w_next = W[i + 1] if i + 1 < n else W[i] * p.taper
        g = p.gap_ratio * L[i] / 2
        verts = trapezoid_vertices(L[i] - 2 * g, W[i], w_next, T[i], 0.0)
        verts = [v + (g if k % 3 == 0 else 0.0) for k, v in enumerate(verts)]
        assets.append(f'<mesh name="unit{i}" vertex="{_v(*verts)}"/>')

    bx, by, byaw = base_pose
    z0 = p.table_clearance
    # The mount: a dark clamp block behind the base, visual only.
    mlen = 0.6 * L[0]
    world.append(
        f'<body name="spirob_base" pos="{_v(bx, by, 0)}" euler="0 0 {_f(byaw)}">'
    )
    pad = indent
    world.append(
        f'{pad}<geom name="mount" type="box" size="{_v(mlen / 2, 0.75 * W[0], T[0] / 2 + 0.002)}" '
        f'pos="{_v(-mlen / 2, 0, z0 + T[0] / 2)}" material="spirob_mount" contype="0" conaffinity="0" group="1"/>'
    )
    depth = 1
    for i in range(n):
        pad = indent * depth
        pos = _v(0, 0, 0) if i == 0 else _v(L[i - 1], 0, 0)
        world.append(f'{pad}<body name="unit{i}" pos="{pos}">')
        inner = pad + indent
        if i > 0:
            j = i - 1
            world.append(
                f'{inner}<joint name="j{j}" type="hinge" axis="0 0 1" range="{_v(-lim, lim)}" '
                f'stiffness="{_f(stiff[j])}" damping="{_f(damp[j])}" armature="{_f(arm[j])}" '
                f'frictionloss="{_f(p.joint_frictionloss)}" solreflimit="{_v(*p.limit_solref)}" '
                f'solimplimit="{_v(*p.limit_solimp)}"/>'
            )
        mat = "spirob_tip" if i == n - 1 else "spirob_body"
        world.append(
            f'{inner}<geom name="unit{i}" type="mesh" mesh="unit{i}" pos="0 0 {_f(z0)}" material="{mat}" '
            f'density="{_f(p.density)}" contype="{ROBOT_CONTYPE}" conaffinity="{con}" condim="3" '
            f'friction="{_f(p.friction)} 0.005 0.0001" solref="{_v(*p.contact_solref)}" '
            f'solimp="{_v(*p.contact_solimp)}"/>'
        )
        e = p.site_axial_ratio * L[i]
        d = p.site_offset_ratio * W[i] / 2
        d_end = p.site_offset_ratio * (W[i + 1] if i + 1 < n else W[i] * p.taper) / 2
        zs = z0 + T[i] / 2
        size = _f(max(0.15 * W[i], 0.0005))
        for side, sgn in (("L", 1.0), ("R", -1.0)):
            if p.sites_per_link == 1:
                dm = (d + d_end) / 2
                world.append(f'{inner}<site name="s{side}{i}a" pos="{_v(L[i] / 2, sgn * dm, zs)}" size="{size}" group="4"/>')
                continue
            world.append(f'{inner}<site name="s{side}{i}a" pos="{_v(e, sgn * d, zs)}" size="{size}" group="4"/>')
            dd = d + (d_end - d) * (L[i] - e) / L[i]
            world.append(f'{inner}<site name="s{side}{i}b" pos="{_v(L[i] - e, sgn * dd, zs)}" size="{size}" group="4"/>')
        if i == n - 1:
            world.append(f'{inner}<site name="tip" pos="{_v(L[i], 0, zs)}" size="{size}" group="4"/>')
        depth += 1
    for i in range(n, 0, -1):
        world.append(f"{indent * i}</body>")
    world.append("</body>")

    trgba = look.tendon_rgba if look.show_tendons else (0, 0, 0, 0)
    for side, name in (("L", "left"), ("R", "right")):
        tendons.append(
            f'<spatial name="{name}" width="{_f(p.tendon_width)}" rgba="{_v(*trgba)}" '
            f'frictionloss="{_f(p.tendon_frictionloss)}" damping="{_f(p.tendon_damping)}">'
        )
        for i in range(n):
            tendons.append(f'{indent}<site site="s{side}{i}a"/>')
            if p.sites_per_link == 2:
                tendons.append(f'{indent}<site site="s{side}{i}b"/>')
        tendons.append("</spatial>")
    gear = -1.0 / p.spool_radius  # negative: positive torque shortens (pulls) the tendon
    for name in ("left", "right"):
        actuators.append(
            f'<motor name="{name}" tendon="{name}" gear="{_f(gear)}" ctrllimited="true" '
            f'ctrlrange="{_v(p.torque_min, p.torque_max)}"/>'
        )
    return assets, world, tendons, actuators


def spirob_xml(p: SpiRobParams | None = None, look: RobotLook = RobotLook()) -> str:
    """A standalone MJCF of the robot alone (for inspection; scenes come from ``builder``)."""
    from spirob.builder import scene_xml  # local: builder imports this module

    return scene_xml(None, p or SpiRobParams(), look=look)
