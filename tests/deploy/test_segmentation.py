"""SWIM perception: segment the first frame, map it to the table, build the virtual scene; and the
direct deployment's rectified policy view.

Frames are real renders: the nominal world's camera (``SpiRobEnv``, whose ``project`` is its exact
camera model) and the physical twin's (perspective, lens distortion, white balance, exposure,
noise, then JPEG as its MJPEG stream sends it) through the twin's committed calibration. Errors
are against the true (for the twin: hand-placed) poses.
"""

from __future__ import annotations

import math
import re
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest

from spirob.env import SpiRobEnv
from spirob.sampling import get_condition
from spirob.scene import Colour, Direction, ObjectSpec, Role, SceneSpec, Shape, Task, Workspace
from swim_deploy.rectify import PolicyView
from swim_deploy.scene_estimate import (
    ProjectorCalibration, TargetError, WorkspaceError, estimate_scene, place)
from swim_deploy.segmentation import SegmentationError, fit_shape, segment, wrap_yaw, yaw_error

ROOT = Path(__file__).resolve().parents[2]
CALIBRATION = ROOT / "configs" / "calibration" / "twin.yaml"
SAMPLE = [("reaching", 0), ("reaching", 1), ("grasping", 0), ("grasping", 2), ("grasping", 3)]
PACKING = [("packing", 0), ("packing", 1)]

#: Stated errors. Nominal 256x256 view (2.7 mm/px, orthographic): centroid <= 1 mm. Nominal at
#: 512x512 (1.4 mm/px, like the twin's webcam): yaw <= 4 deg. Twin through its calibration, with
#: heights measured from parallax: position <= 3 mm (benchmark p95 ~1.7 mm), yaw <= 5 deg.
NOMINAL_CENTROID_MM = 1.0
NOMINAL_YAW_DEG = 4.0
TWIN_POSITION_MM = 3.0
TWIN_YAW_DEG = 5.0


def _match(objects, x: float, y: float) -> ObjectSpec:
    return min(objects, key=lambda o: math.hypot(o.x - x, o.y - y))


# ----- nominal frames -------------------------------------------------------------------------
@pytest.fixture(scope="module")
def env256():
    e = SpiRobEnv(image_size=256)
    yield e
    e.close()


@pytest.fixture(scope="module")
def env512():
    e = SpiRobEnv(image_size=512)
    yield e
    e.close()


def _nominal(env: SpiRobEnv, spec: SceneSpec):
    img = env.reset(spec).image
    return img, segment(img), ProjectorCalibration.from_env(env)


@pytest.mark.parametrize("task,index", SAMPLE)
def test_nominal_policy_view_finds_every_object_and_its_centroid(env256, task, index):
    spec = get_condition(task, "test", index)
    _, dets, cal = _nominal(env256, spec)
    assert len(dets) == len(spec.objects), [d.name for d in dets]
    for obj in spec.objects:
        centres = [cal.pixel_to_table(np.array(d.centroid_px), z=obj.height) for d in dets]
        k = int(np.argmin([math.hypot(c[0] - obj.x, c[1] - obj.y) for c in centres]))
        err = 1000 * math.hypot(centres[k][0] - obj.x, centres[k][1] - obj.y)
        assert dets[k].colour is obj.colour, (obj.name, dets[k].name)
        assert err <= NOMINAL_CENTROID_MM, f"{obj.name}: centroid {err:.2f} mm off"


@pytest.mark.parametrize("task,index", SAMPLE)
def test_nominal_shapes_and_yaws_at_webcam_resolution(env512, task, index):
    spec = get_condition(task, "test", index)
    _, dets, cal = _nominal(env512, spec)
    est = estimate_scene(dets, cal, spec.instruction, spec.task)
    assert len(est.objects) == len(spec.objects)
    for obj in spec.objects:
        e = _match(est.objects, obj.x, obj.y)
        assert (e.colour, e.shape, e.role) == (obj.colour, obj.shape, obj.role), (obj, e)
        assert math.degrees(yaw_error(e.yaw, obj.yaw, obj.shape)) <= NOMINAL_YAW_DEG, (obj, e.yaw)
        assert abs(e.size - obj.size) <= 0.0015, (obj.name, e.size, obj.size)
    # image yaw: table yaw + 90 deg for the nominal camera (image up = +x)
    for d in dets:
        obj = _match(spec.objects, *cal.pixel_to_table(np.array(d.centroid_px)))
        assert math.degrees(yaw_error(d.yaw, obj.yaw + math.pi / 2, obj.shape)) <= NOMINAL_YAW_DEG


@pytest.mark.parametrize("task,index", PACKING)
def test_the_robot_is_never_detected(env256, task, index):
    spec = get_condition(task, "test", index)
    env256.reset(spec)
    assert segment(env256.render()) == []
    side = 0 if spec.direction is Direction.LEFT else 1
    for _ in range(12):  # curl it up: a coiled body is still no object
        u = np.zeros(2)
        u[side] = 0.12
        env256.step(u)
    img = env256.render()
    assert (img.astype(int).sum(axis=2) > 700).sum() > 300  # the white body is in view
    assert segment(img) == []


# ----- roles and refusals -------------------------------------------------------------------
def _scene(objects, instruction="grasp the green hexagonal prism", task=Task.GRASPING) -> SceneSpec:
    return SceneSpec(task, instruction, objects=tuple(objects))


GREEN_HEX = ObjectSpec(Shape.HEXAGONAL_PRISM, Colour.GREEN, 0.26, 0.10, yaw=0.3, size=0.02, role=Role.TARGET)
RED_CYL = ObjectSpec(Shape.CYLINDER, Colour.RED, 0.10, -0.15, size=0.025)
BLUE_STAR = ObjectSpec(Shape.PENTAGRAM, Colour.BLUE, 0.35, -0.12, yaw=1.0, size=0.025)


def test_the_target_is_the_object_the_instruction_names(env512):
    spec = _scene([GREEN_HEX, RED_CYL, BLUE_STAR])
    _, dets, cal = _nominal(env512, spec)
    est = estimate_scene(dets, cal, spec.instruction, spec.task)
    assert est.target.name == "green hexagonal prism"
    assert math.hypot(est.target.x - GREEN_HEX.x, est.target.y - GREEN_HEX.y) < 0.002
    other = estimate_scene(dets, cal, "reach the blue pentagram", Task.REACHING)
    assert other.target.name == "blue pentagram" and other.task is Task.REACHING
    assert sum(o.role is Role.TARGET for o in other.objects) == 1
    pack = estimate_scene(dets, cal, "curl up to the right", Task.PACKING)
    assert pack.target is None and pack.direction is Direction.RIGHT and len(pack.objects) == 3


def test_missing_target_is_refused_naming_what_was_seen(env512):
    spec = _scene([GREEN_HEX, RED_CYL, BLUE_STAR])
    _, dets, cal = _nominal(env512, spec)
    with pytest.raises(TargetError, match=r"^no green cylinder in the image \(saw: "):
        estimate_scene(dets, cal, "grasp the green cylinder", Task.GRASPING)
    with pytest.raises(TargetError) as info:
        estimate_scene(dets, cal, "grasp the green cylinder", Task.GRASPING)
    seen = set(str(info.value).split("(saw: ")[1][:-1].split(", "))
    assert seen == {"red cylinder", "blue pentagram", "green hexagonal prism"}


def test_two_matching_targets_are_refused(env512):
    twin_hex = replace(GREEN_HEX, x=0.36, y=-0.16, role=Role.DISTRACTOR)
    spec = _scene([GREEN_HEX, twin_hex, RED_CYL], instruction="reach the red cylinder", task=Task.REACHING)
    _, dets, cal = _nominal(env512, spec)
    with pytest.raises(TargetError, match=r"^two green hexagonal prisms in the image \(at "):
        estimate_scene(dets, cal, "grasp the green hexagonal prism", Task.GRASPING)


def test_instruction_and_task_must_agree(env256):
    spec = _scene([GREEN_HEX, RED_CYL])
    _, dets, cal = _nominal(env256, spec)
    with pytest.raises(ValueError, match="names no object"):
        estimate_scene(dets, cal, "curl to the left", Task.GRASPING)
    with pytest.raises(ValueError, match="names no shape"):
        estimate_scene(dets, cal, "grasp the green thing", Task.GRASPING)
    with pytest.raises(ValueError, match="gives no direction"):
        estimate_scene(dets, cal, "curl up", Task.PACKING)


def _moved(index: int, x: float, y: float):
    """A scene transform that puts object ``index`` at (x, y): beyond what a spec may say."""
    def move(xml: str) -> str:
        return re.sub(rf'(<body name="obj{index}" pos=")[^"]*(")', rf"\g<1>{x} {y} 0\g<2>", xml, count=1)
    return move


def test_object_outside_the_workspace_is_refused():
    spec = _scene([GREEN_HEX, RED_CYL])
    env = SpiRobEnv(image_size=256, scene_transform=_moved(1, 0.49, -0.15))  # x_max is 0.45
    try:
        _, dets, cal = _nominal(env, spec)
    finally:
        env.close()
    assert len(dets) == 2
    with pytest.raises(WorkspaceError, match=r"the red cylinder at \(0\.49\d, -0\.15\d\) m lies outside the workspace"):
        estimate_scene(dets, cal, spec.instruction, spec.task)


def test_object_just_over_the_edge_is_moved_in(env256):
    ws = Workspace(x_max=0.40)  # the red cylinder (x 0.35 + 25 mm) sits 3 mm over this edge
    spec = _scene([GREEN_HEX, replace(RED_CYL, x=0.378, y=-0.15)])
    _, dets, cal = _nominal(env256, spec)
    est = estimate_scene(dets, cal, spec.instruction, spec.task, workspace=ws)
    cyl = _match(est.objects, 0.378, -0.15)
    assert cyl.x + cyl.size <= 0.40 + 1e-9 and cyl.x > 0.370
    with pytest.raises(WorkspaceError, match="outside the workspace"):
        estimate_scene(dets, cal, spec.instruction, spec.task, workspace=Workspace(x_max=0.39))


def test_object_cut_off_by_the_image_border_is_refused(env256):
    img = env256.reset(_scene([GREEN_HEX, RED_CYL])).image
    u = int(round(env256.project(np.array([[RED_CYL.x, RED_CYL.y]]))[0, 0] * 256))
    cut = np.ascontiguousarray(img[:, u - 3:])  # the cylinder now touches the left border
    cal = ProjectorCalibration(env256.projector, cut.shape[1], cut.shape[0])
    dets = segment(cut)
    assert any(d.touches_border and d.colour is Colour.RED for d in dets)
    with pytest.raises(WorkspaceError, match="cut off by the image border"):
        estimate_scene(dets, cal, "grasp the green hexagonal prism", Task.GRASPING)


@pytest.mark.parametrize("bad,what", [
    ([[0, 0, 0]], "numpy array"),
    (np.zeros((64, 64), np.uint8), "shape (64, 64)"),
    (np.zeros((64, 64, 4), np.uint8), "shape (64, 64, 4)"),
    (np.zeros((64, 64, 3), np.float32), "dtype float32"),
    (np.zeros((8, 8, 3), np.uint8), "too small"),
])
def test_bad_image_input_is_refused(bad, what):
    with pytest.raises(SegmentationError, match=re.escape(what)):
        segment(bad)


def test_shape_fits_recover_known_footprints():
    """The fitting maths alone, on exact outlines (dense, so no pixels are involved)."""
    from spirob.scene import footprint

    for shape, yaw in ((Shape.PENTAGRAM, 1.1), (Shape.HEXAGONAL_PRISM, -0.4), (Shape.RECTANGULAR_PRISM, 2.5)):
        pts = footprint(shape, 0.025, 0.1, -0.2, yaw, aspect=0.7)
        dense = np.concatenate([np.linspace(a, b, 50, endpoint=False) for a, b in zip(pts, np.roll(pts, -1, 0))])
        fit = fit_shape(dense, shape)
        assert abs(fit.size - 0.025) < 1e-4 and np.allclose(fit.centre, [0.1, -0.2], atol=1e-5)
        assert yaw_error(fit.yaw, yaw, shape) < 1e-3 and 0.0 <= fit.yaw < 2 * math.pi
        assert fit.yaw == pytest.approx(wrap_yaw(yaw, shape), abs=1e-3)
        if shape is Shape.RECTANGULAR_PRISM:
            assert fit.aspect == pytest.approx(0.7, abs=1e-3)


# ----- the twin's frames through its calibration -------------------------------------------
class Twin:
    """The physical twin's first frames as its MJPEG stream sends them, and its calibration."""

    def __init__(self) -> None:
        from swim_hardware.calibration import Calibration
        from swim_twin.camera import insert_into_scene
        from swim_twin.config import load
        from swim_twin.plant import TwinPlant
        from swim_twin.rig import camera_spec

        cfg = load()
        self.spec = camera_spec(cfg)
        self.plant = TwinPlant(cfg, scene_transform=lambda xml: insert_into_scene(xml, self.spec))
        self.calibration = Calibration.load(CALIBRATION)
        self._cam, self._model = None, None

    def layout(self, scene: SceneSpec, seed: int) -> SceneSpec:
        return self.plant.layout(scene, seed)

    def shot(self) -> np.ndarray:
        from swim_twin.camera import TwinCamera

        if self._model is not self.plant.model:
            if self._cam is not None:
                self._cam.close()
            self._cam, self._model = TwinCamera(self.plant.model, self.spec, seed=0), self.plant.model
        rgb = self._cam.render(self.plant.env.data)
        ok, buf = cv2.imencode(".jpg", rgb[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, self.spec.jpeg_quality])
        assert ok
        return np.ascontiguousarray(cv2.imdecode(buf, cv2.IMREAD_COLOR)[..., ::-1])

    def frame(self, scene: SceneSpec, seed: int) -> tuple[SceneSpec, np.ndarray]:
        placed = self.layout(scene, seed)
        return placed, self.shot()

    def close(self) -> None:
        if self._cam is not None:
            self._cam.close()


@pytest.fixture(scope="module")
def twin():
    t = Twin()
    yield t
    t.close()


@pytest.mark.parametrize("task,index", SAMPLE + PACKING[:1])
def test_twin_frames_give_the_placed_scene(twin, task, index):
    cal = twin.calibration
    placed, img = twin.frame(get_condition(task, "test", index), seed=index)
    assert img.shape == (480, 640, 3)
    dets = segment(img)
    est = estimate_scene(dets, cal, placed.instruction, placed.task)
    assert len(est.objects) == len(placed.objects), [d.name for d in dets]
    assert est.direction == placed.direction
    for obj in placed.objects:
        e = _match(est.objects, obj.x, obj.y)
        err = 1000 * math.hypot(e.x - obj.x, e.y - obj.y)
        assert (e.colour, e.shape, e.role) == (obj.colour, obj.shape, obj.role), (obj, e)
        assert err <= TWIN_POSITION_MM, f"{obj.name}: {err:.2f} mm off"
        assert math.degrees(yaw_error(e.yaw, obj.yaw, obj.shape)) <= TWIN_YAW_DEG, (obj, e.yaw)


@pytest.mark.parametrize("exposure,white_balance", [(0.9, (1.05, 0.95, 0.95)), (1.1, (0.95, 1.05, 1.05))])
def test_twin_colours_survive_the_published_light_and_white_balance_ranges(twin, exposure, white_balance):
    from swim_twin.camera import TwinCamera

    placed = twin.layout(get_condition("reaching", "test", 2), 11)
    look = replace(twin.spec, exposure_gain=exposure, white_balance=white_balance)
    with TwinCamera(twin.plant.model, look, seed=11) as cam:
        rgb = cam.render(twin.plant.env.data)
    ok, buf = cv2.imencode(".jpg", rgb[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, look.jpeg_quality])
    img = np.ascontiguousarray(cv2.imdecode(buf, cv2.IMREAD_COLOR)[..., ::-1])
    est = estimate_scene(segment(img), twin.calibration, placed.instruction, placed.task)
    assert sorted(o.name for o in est.objects) == sorted(o.name for o in placed.objects)
    for obj in placed.objects:
        e = _match(est.objects, obj.x, obj.y)
        assert 1000 * math.hypot(e.x - obj.x, e.y - obj.y) <= TWIN_POSITION_MM


def test_twin_heights_matter_and_parallax_measures_them(twin):
    """An object far from the nadir: unprojected at the table plane it is ~10 mm off; at its
    measured (parallax) height within the stated error."""
    cal = twin.calibration
    tall = ObjectSpec(Shape.CYLINDER, Colour.BLUE, -0.05, 0.25, size=0.025, height=0.04, role=Role.TARGET)
    placed, img = twin.frame(_scene([tall], "reach the blue cylinder", Task.REACHING), seed=7)
    (det,) = segment(img)
    truth = placed.objects[0]
    on_table = place(det, cal, 0.0)
    assert math.hypot(on_table.x - truth.x, on_table.y - truth.y) > 0.008
    est = estimate_scene([det], cal, placed.instruction, placed.task)
    assert abs(est.objects[0].height - 0.04) < 0.004
    assert math.hypot(est.objects[0].x - truth.x, est.objects[0].y - truth.y) < 0.0015


# ----- the direct deployment's policy view -------------------------------------------------
def test_policy_view_puts_the_table_where_training_had_it(twin, env256):
    """A flat checkerboard on the twin's table, warped into the policy's view, has its corners
    where the nominal camera projects them (< 0.5 px; they lie 3 mm up, the board's thickness)."""
    from swim_hardware.calibration import BoardPose, Checkerboard, detect_corners, table_corners
    from swim_twin.board import BoardPlacement, set_board_pose

    empty = SceneSpec(Task.PACKING, "curl to the left", direction=Direction.LEFT)
    twin.layout(empty, 0)
    env256.reset(empty)
    view = PolicyView(twin.calibration, size=256, plane_z=0.003)
    assert view.coverage > 0.99  # the twin misses a sliver of one corner of the window
    pose = BoardPose(0.20, 0.185, 0.003, 0.0, 0.0, 0.0)
    set_board_pose(twin.plant.model, twin.plant.env.data, BoardPlacement(*pose))
    try:
        rgb = twin.shot()
    finally:
        set_board_pose(twin.plant.model, twin.plant.env.data, None)
    out = view(rgb)
    assert out.shape == (256, 256, 3) and out.dtype == np.uint8
    corners = detect_corners(out, Checkerboard())
    assert corners is not None
    truth = env256.project(table_corners(Checkerboard(), pose)[:, :2], z=0.003) * 256 - 0.5
    assert float(np.abs(corners - truth).max()) < 0.5
    # the identity check the other way: a wrong plane moves the corners away from training's
    far = PolicyView(twin.calibration, size=256, plane_z=0.05)(rgb)
    moved = detect_corners(far, Checkerboard())
    assert moved is None or float(np.abs(moved - truth).max()) > 1.0


def test_policy_view_refuses_frames_it_was_not_calibrated_for(twin):
    cal = twin.calibration
    view = PolicyView(cal)
    with pytest.raises(ValueError, match="frame is 320x240 but the calibration is for 640x480"):
        view(np.zeros((240, 320, 3), np.uint8))
    with pytest.raises(ValueError, match="HxWx3 uint8"):
        view(np.zeros((480, 640), np.uint8))
    with pytest.raises(ValueError, match="size must be"):
        PolicyView(cal, size=4)
    tall = view.parallax_m(np.array([[0.45, 0.30], [0.17, 0.0]]), 0.04)
    assert tall[0] > 0.010 and tall[1] < 0.002  # far out shifts, under the camera not
