"""SpiRobEnv physics, contacts, snapshots and the camera projection against rendered pixels."""

from __future__ import annotations

import math

import numpy as np
import pytest

from spirob.camera import CameraSpec, RenderStyle
from spirob.env import SpiRobEnv
from spirob.scene import Colour, Direction, ObjectSpec, Role, SceneSpec, Shape, Task


def _packing(reset: tuple[float, ...] = ()) -> SceneSpec:
    from spirob.scene import RobotSpec

    return SceneSpec(Task.PACKING, "curl to the left", robot=RobotSpec(reset_joints=reset), direction=Direction.LEFT)


def _grasp(anchored: bool = True, distractor_at: tuple[float, float] | None = None) -> SceneSpec:
    objs = [ObjectSpec(Shape.CYLINDER, Colour.GREEN, 0.28, 0.055, size=0.03, role=Role.TARGET, anchored=anchored)]
    if distractor_at is not None:
        objs.append(ObjectSpec(Shape.HEXAGONAL_PRISM, Colour.RED, *distractor_at, size=0.03))
    return SceneSpec(Task.GRASPING, "grasp the green cylinder", objects=tuple(objs))


def _run(env: SpiRobEnv, command, steps: int):
    obs = None
    for _ in range(steps):
        obs = env.step(np.asarray(command, dtype=float))
    return obs


@pytest.fixture(scope="module")
def env() -> SpiRobEnv:
    return SpiRobEnv(render=False)


def test_zero_torque_rests_straight_and_returns_straight(env: SpiRobEnv) -> None:
    env.reset(_packing())
    obs = _run(env, [0.0, 0.0], 10)
    assert np.abs(env.joint_angles()).max() < 1e-6
    assert np.abs(obs.backbone[:, 1]).max() < 1e-6
    assert obs.backbone[-1, 0] == pytest.approx(env.params.body_length, rel=1e-6)
    # from a bent reset, the springs straighten it again
    env.reset(_packing(tuple([0.2] * 24)))
    _run(env, [0.0, 0.0], 30)
    assert np.abs(env.joint_angles()).max() < math.radians(1.0)


@pytest.mark.parametrize("channel, sign", [(0, 1.0), (1, -1.0)])
def test_each_tendon_curls_its_own_side_from_the_tip(env: SpiRobEnv, channel: int, sign: float) -> None:
    env.reset(_packing())
    l0 = env.tendon_lengths()
    cmd = np.zeros(2)
    cmd[channel] = 0.5 * env.command_high[channel]
    obs = _run(env, cmd, 20)
    q = env.joint_angles()
    assert np.all(sign * q > 0)  # every joint bends to that side
    assert sign * q.sum() > 2 * math.pi  # winds more than one full turn (packing)
    assert abs(q[-1]) >= abs(q[0])  # tip first: distal joints bend more
    assert sign * obs.backbone[-1, 1] > 0.02  # tip on that side (+y = left)
    lengths = env.tendon_lengths()
    assert lengths[channel] < l0[channel] - 0.01  # the pulled tendon shortened
    assert lengths[1 - channel] > lengths[channel]


def test_both_tendons_cancel_and_keep_it_straight(env: SpiRobEnv) -> None:
    env.reset(_packing())
    _run(env, env.command_high, 10)
    assert np.abs(env.joint_angles()).max() < math.radians(0.5)


def test_command_validation_names_the_channel(env: SpiRobEnv) -> None:
    env.reset(_packing())
    with pytest.raises(ValueError, match=r"command\[1\] \(right\)"):
        env.step(np.array([0.0, env.command_high[1] + 0.01]))
    with pytest.raises(ValueError, match=r"command\[0\].*finite"):
        env.step(np.array([np.nan, 0.0]))
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(3))
    with pytest.raises(ValueError, match=r"robot.reset_joints"):
        env.reset(_packing(tuple([0.0] * 23)))


def test_anchored_target_does_not_move_but_gets_wrapped(env: SpiRobEnv) -> None:
    env.reset(_grasp(anchored=True))
    pose0 = env.object_poses()
    for k in range(30):
        env.step(np.array([min(env.command_high[0], 0.004 * (k + 1)), 0.0]))
    state = env.body_state()
    assert state.target_contacts.sum() >= 3
    assert np.allclose(env.object_poses(), pose0, atol=1e-12)
    # an unanchored target is pushed by the same motion (so the check above can fail)
    env.reset(_grasp(anchored=False))
    for k in range(30):
        env.step(np.array([min(env.command_high[0], 0.004 * (k + 1)), 0.0]))
    assert np.linalg.norm(env.object_poses()[0, :2] - pose0[0, :2]) > 1e-3


def test_distractors_never_touch(env: SpiRobEnv) -> None:
    # a distractor right in the curling path: the body passes through it without contact
    spec = SceneSpec(
        Task.PACKING, "curl to the left", direction=Direction.LEFT,
        objects=(ObjectSpec(Shape.HEXAGONAL_PRISM, Colour.RED, 0.25, 0.09, size=0.03),),
    )
    env.reset(spec)
    overlapped = False
    for k in range(25):
        env.step(np.array([min(env.command_high[0], 0.004 * (k + 1)), 0.0]))
        assert env.data.ncon == 0 and env.contacts() == []
        overlapped |= bool(np.any(np.linalg.norm(env.backbone() - [0.25, 0.09], axis=1) < 0.02))
    assert overlapped  # the body really went through the distractor's footprint


def test_snapshot_restore_replays_identically(env: SpiRobEnv) -> None:
    env.reset(_grasp())
    _run(env, [0.03, 0.0], 5)
    snap = env.snapshot()
    a = _run(env, [0.06, 0.01], 5).backbone
    env.restore(snap)
    assert env.step_count == 5
    b = _run(env, [0.06, 0.01], 5).backbone
    assert np.array_equal(a, b)


def test_reset_reuses_model_for_same_geometry(env: SpiRobEnv) -> None:
    env.reset(_grasp())
    model = env.model
    env.reset(SceneSpec(Task.GRASPING, "wrap the green cylinder", objects=_grasp().objects))
    assert env.model is model
    assert env._renderer is None  # render=False never touches the renderer
    assert env.reset(_grasp()).image is None


def _marker_centroids(env: SpiRobEnv, points: np.ndarray) -> np.ndarray:
    """Render one magenta disc per point and return its pixel centroid (x, y), normalised."""
    out = []
    size = env.image_size
    for p in points:
        img = env.render(markers=p[None], marker_radius=0.006).astype(int)
        mask = (img[..., 0] > 200) & (img[..., 1] < 80) & (img[..., 2] > 200)
        assert mask.sum() >= 6, "marker not visible"
        rows, cols = np.nonzero(mask)
        out.append([(cols.mean() + 0.5) / size, (rows.mean() + 0.5) / size])
    return np.array(out)


@pytest.mark.parametrize(
    "style",
    [RenderStyle(), RenderStyle(camera=CameraSpec(orthographic=False, roll_deg=8.0, centre_x=0.2, height=1.2))],
    ids=["orthographic", "perspective-rolled"],
)
def test_anchor_projection_matches_rendered_pixels(style: RenderStyle) -> None:
    env = SpiRobEnv(render=True, image_size=256, style=style)
    try:
        env.reset(_packing())
        obs = _run(env, [0.03, 0.0], 15)  # a curled body: anchors spread over the image
        assert obs.image is not None and obs.image.shape == (256, 256, 3) and obs.image.dtype == np.uint8
        pts = env.anchor_points()
        got = _marker_centroids(env, pts)
        want = env.project(pts, z=env.marker_height())
        assert np.abs(got - want).max() * 256 < 0.75  # sub-pixel agreement
        if not style.camera.orthographic:
            assert np.abs(want - obs.anchors).max() * 256 < 3.0  # the anchors are seen on the body top
        else:
            assert np.abs(got - obs.anchors).max() * 256 < 0.75
        assert np.all((obs.anchors >= 0) & (obs.anchors <= 1))
        # the tip anchor is left of the base in the image when curled left
        base_uv = env.project(np.zeros((1, 2)))[0]
        assert obs.anchors[1, 0] < base_uv[0]
        assert np.allclose(env.unproject(env.project(pts)), pts, atol=1e-9)
    finally:
        env.close()


def test_body_renders_where_the_backbone_is() -> None:
    env = SpiRobEnv(render=True, image_size=256)
    try:
        obs = env.reset(_grasp())
        img = obs.image.astype(int)
        body = (img.min(axis=2) > 200)  # the off-white body on the grey table
        uv = env.project(obs.backbone[:12])
        for u, v in uv:
            c, r = int(u * 256), int(v * 256)
            assert body[max(r - 1, 0): r + 2, max(c - 1, 0): c + 2].any()
        target_uv = env.project(np.array([[0.28, 0.055]]))[0]
        px = img[int(target_uv[1] * 256), int(target_uv[0] * 256)]
        assert px[1] > 120 and px[0] < 100  # green target where the spec puts it
    finally:
        env.close()
