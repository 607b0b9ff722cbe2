"""The twin's camera: its ground truth is OpenCV's model exactly, its lens bows straight edges as
k1/k2 say, its exposure/white balance/noise are what the spec says; the board and MJPEG stream."""

from __future__ import annotations

import dataclasses
import time
import urllib.error
import urllib.request

import cv2
import mujoco
import numpy as np
import pytest

from spirob.builder import scene_xml
from swim_hardware.calibration import Checkerboard, detect_corners
from swim_twin.board import BoardPlacement, BoardSpec, board_xml, corner_points, parse_pose_request, set_board_pose
from swim_twin.camera import (CameraSpecError, FrameDelay, TwinCamera, TwinCameraSpec, camera_xml, canvas, extrinsics,
                              insert_into_scene, intrinsics)
from swim_twin.mjpeg import MjpegServer

BOARD = BoardSpec()
HOST_BOARD = Checkerboard(BOARD.cols, BOARD.rows, BOARD.square)


def _world(spec: TwinCameraSpec, extra: str = "", board: bool = True):
    xml = insert_into_scene(scene_xml(None), spec, board_spec=BOARD if board else None)
    if extra:
        xml = xml.replace("</worldbody>", extra + "\n  </worldbody>", 1)
    model = mujoco.MjModel.from_xml_string(xml)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    return model, data


@pytest.fixture(scope="module")
def twin():
    spec = TwinCameraSpec()
    model, data = _world(spec)
    cam = TwinCamera(model, spec, seed=11)
    yield spec, model, data, cam
    cam.close()


# ----- ground truth ---------------------------------------------------------------------------
PLACEMENTS = [BoardPlacement.flat(0.12, 0.22, 0.0, BOARD), BoardPlacement.flat(0.30, -0.22, 25.0, BOARD),
              BoardPlacement(0.30, 0.17, 0.12, 22.0, -15.0, 40.0), BoardPlacement(0.05, -0.12, 0.14, -10.0, 28.0, -70.0)]


def test_projectpoints_with_the_spec_lands_on_the_rendered_corners(twin):
    """cv2.projectPoints(K, dist, rvec, tvec of the spec) puts board corners where the rendered,
    distorted, noisy image shows them: < 0.5 px for all but aliasing outliers, no bias."""
    spec, model, data, cam = twin
    k, d = intrinsics(spec)
    rvec, tvec = extrinsics(spec)
    errs, wrong_cx, no_lens = [], [], []
    for pl in PLACEMENTS:
        set_board_pose(model, data, pl)
        found = detect_corners(cam.render(data), HOST_BOARD)
        assert found is not None, pl
        truth = corner_points(BOARD, pl)
        pred = cv2.projectPoints(truth, rvec, tvec, k, d)[0].reshape(-1, 2)
        res = found - pred
        assert np.linalg.norm(res.mean(axis=0)) < 0.1, (pl, res.mean(axis=0))  # no systematic offset
        errs.append(np.linalg.norm(res, axis=1))
        k_off = k.copy()
        k_off[0, 2] += 0.5  # the classic half-pixel convention slip
        wrong_cx.append(np.linalg.norm(found - cv2.projectPoints(truth, rvec, tvec, k_off, d)[0].reshape(-1, 2), axis=1))
        no_lens.append(np.linalg.norm(found - cv2.projectPoints(truth, rvec, tvec, k, np.zeros(5))[0].reshape(-1, 2),
                                      axis=1))
    e = np.concatenate(errs)
    print(f"corner error: mean {e.mean():.3f} px, 95% {np.percentile(e, 95):.3f} px, max {e.max():.3f} px")
    assert e.mean() < 0.2 and np.percentile(e, 95) < 0.5 and e.max() < 0.75
    assert np.concatenate(wrong_cx).mean() > e.mean() + 0.25  # the check sees a half-pixel slip
    no_lens = np.concatenate(no_lens)
    assert no_lens.mean() > e.mean() + 0.2 and no_lens.max() > 1.0  # and a missing lens model


def test_a_straight_table_edge_bows_as_k1_k2_say():
    """A long dark bar near the top of the image: its straight edge, rendered through the lens,
    follows the distorted projection (not a straight line, not the pinhole one)."""
    spec = dataclasses.replace(TwinCameraSpec(), noise_sigma=0.0)
    x0 = 0.495  # the bar's near edge (m); its near side wall ends at z = 0
    bar = (f'<geom name="edge_bar" type="box" size="0.01 0.7 0.0005" pos="{x0 + 0.01} 0 0.0005" '
           'rgba="0.03 0.03 0.03 1" contype="0" conaffinity="0"/>')
    model, data = _world(spec, bar, board=False)
    with TwinCamera(model, spec) as cam:
        g = cv2.cvtColor(cam.render(data), cv2.COLOR_RGB2GRAY).astype(float)
    k, d = intrinsics(spec)
    rvec, tvec = extrinsics(spec)
    ys = np.linspace(-0.7, 0.7, 2001)
    line = np.column_stack([np.full_like(ys, x0), ys, np.zeros_like(ys)])

    def curve(dist):
        p = cv2.projectPoints(line, rvec, tvec, k, dist)[0].reshape(-1, 2)
        order = np.argsort(p[:, 0])
        return np.interp(us, p[order, 0], p[order, 1])

    us = np.arange(10, spec.width - 10)
    model_v, pinhole_v = curve(d), curve(np.zeros(5))
    meas = []
    for u, v in zip(us, model_v):  # sub-pixel 50 % crossing, dark bar above, table below
        col, v0 = g[:, u], int(v)
        mid = (col[max(v0 - 10, 0):max(v0 - 4, 1)].mean() + col[v0 + 6:v0 + 12].mean()) / 2
        seg = col[v0 - 4:v0 + 6]
        i = np.nonzero((seg[:-1] < mid) & (seg[1:] >= mid))[0][-1]
        meas.append(v0 - 4 + i + (mid - seg[i]) / (seg[i + 1] - seg[i]))
    meas = np.array(meas)
    rms = lambda r: float(np.sqrt(np.mean(r ** 2)))  # noqa: E731
    straight = np.polyval(np.polyfit(us, meas, 1), us)
    print(f"edge: vs lens model {rms(meas - model_v):.3f} px, vs pinhole {rms(meas - pinhole_v):.3f} px, "
          f"vs best straight line {rms(meas - straight):.3f} px; bow {np.ptp(model_v - np.polyval(np.polyfit(us, model_v, 1), us)):.2f} px")
    assert abs(float(np.mean(meas - model_v))) < 0.15 and rms(meas - model_v) < 0.4
    assert rms(meas - pinhole_v) > 0.6 and rms(meas - straight) > 0.45
    assert np.ptp(model_v - np.polyval(np.polyfit(us, model_v, 1), us)) > 1.5  # the lens really bows it


def test_canvas_covers_every_ray_and_fovy_matches_focal_length(twin):
    spec, model, data, cam = twin
    cv = canvas(spec)
    cid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, "twin_cam")
    assert np.isclose(model.cam_fovy[cid], np.degrees(2 * np.arctan(cv.height / 2 / spec.focal_px)))
    assert model.vis.global_.offwidth >= cv.width and model.vis.global_.offheight >= cv.height
    mx, _ = cv2.convertMaps(cam._map1, cam._map2, cv2.CV_32FC1)
    assert mx.min() >= 0 and mx.max() <= cv.width - 1
    assert 'name="twin_cam"' in camera_xml(spec) and "projection" not in camera_xml(spec)  # perspective


def test_exposure_white_balance_and_noise_are_the_specs(twin):
    spec, model, data, _ = twin
    set_board_pose(model, data, None)
    plain = dataclasses.replace(spec, exposure_gain=1.0, white_balance=(1.0, 1.0, 1.0), noise_sigma=0.0)
    with TwinCamera(model, plain) as c0, TwinCamera(model, dataclasses.replace(spec, noise_sigma=0.0)) as c1, \
            TwinCamera(model, spec, seed=3) as c2:
        base, toned, noisy = (c.render(data).astype(float) for c in (c0, c1, c2))
    table = (slice(300, 470), slice(420, 630))  # plain table, no robot
    gains = spec.exposure_gain * np.array(spec.white_balance)
    ratio = toned[table].reshape(-1, 3).mean(0) / base[table].reshape(-1, 3).mean(0)
    np.testing.assert_allclose(ratio, gains, rtol=0.01)
    noise = (noisy - toned)[table]
    assert abs(noise.mean()) < 0.05 and abs(noise.std() - np.sqrt(spec.noise_sigma ** 2 + 1 / 12)) < 0.08


def test_render_speed(twin):
    """Render + distort + noise, and JPEG (as MjpegServer does): printed for the report."""
    spec, model, data, cam = twin
    cam.render(data)
    n, t0 = 20, time.perf_counter()
    for _ in range(n):
        img = cam.render(data)
    t_render = (time.perf_counter() - t0) / n
    t0 = time.perf_counter()
    for _ in range(n):
        cv2.imencode(".jpg", img[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, spec.jpeg_quality])
    t_jpeg = (time.perf_counter() - t0) / n
    print(f"640x480: render+distort+noise {1000 * t_render:.1f} ms, JPEG q{spec.jpeg_quality} {1000 * t_jpeg:.1f} ms "
          f"-> {1 / (t_render + t_jpeg):.0f} fps on one core")
    assert img.shape == (480, 640, 3) and img.dtype == np.uint8
    assert t_render + t_jpeg < 1 / spec.fps * 3  # generous: a loaded 2-core machine


# ----- spec, scene, board ---------------------------------------------------------------------
@pytest.mark.parametrize("data, key, message", [
    ({"focal": 600}, "cam.focal", "unknown key"),
    ({"width": "640"}, "cam.width", "must be an integer"),
    ({"focal_px": -1.0}, "cam.focal_px", "must be > 1.0"),
    ({"distortion": [0.1, 0.2]}, "cam.distortion", "expected a list of 5 numbers"),
    ({"position": [0.1, 0.0, float("nan")]}, "cam.position[2]", "must be a finite number"),
    ({"rotation_deg": [0.0, 25.0, 0.0]}, "cam.rotation_deg[1]", "must be <= 10.0"),
    ({"principal_point": [700, 240]}, "cam.principal_point", "outside the 640x480 image"),
    ({"jpeg_quality": 101}, "cam.jpeg_quality", "must be in [1, 100]"),
])
def test_spec_errors_name_the_key(data, key, message):
    with pytest.raises(CameraSpecError) as ei:
        TwinCameraSpec.from_dict(data, where="cam")
    assert ei.value.key == key and str(ei.value).startswith(f"{key}: ") and message in str(ei.value)


def test_spec_round_trip_and_too_strong_lens():
    spec = TwinCameraSpec()
    assert TwinCameraSpec.from_dict(spec.to_dict()) == spec
    bad = dataclasses.replace(spec, distortion=(0.0, -1.8, 0.0, 0.0, 0.0))
    model, _ = _world(bad, board=False)
    with pytest.raises(CameraSpecError, match="camera.distortion: the lens model does not invert"):
        TwinCamera(model, bad)


def test_scene_insertion_errors_and_camera_check():
    with pytest.raises(ValueError, match="expected exactly one '</worldbody>'"):
        insert_into_scene("<mujoco><asset></asset><visual><global/></visual></mujoco>", TwinCameraSpec())
    xml = insert_into_scene(scene_xml(None), TwinCameraSpec())
    with pytest.raises(ValueError, match="already has a camera named 'twin_cam'"):
        insert_into_scene(xml, TwinCameraSpec())
    model = mujoco.MjModel.from_xml_string(xml)
    with pytest.raises(ValueError, match="model was built with another TwinCameraSpec"):
        TwinCamera(model, dataclasses.replace(TwinCameraSpec(), focal_px=600.0))
    plain = mujoco.MjModel.from_xml_string(scene_xml(None))
    with pytest.raises(ValueError, match="model has no camera 'twin_cam'"):
        TwinCamera(plain, TwinCameraSpec())


def test_board_is_visual_only_and_parks_out_of_sight(twin):
    spec, model, data, cam = twin
    bid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "calib_board")
    geoms = np.nonzero(model.geom_bodyid == bid)[0]
    assert len(geoms) == 1 + (BOARD.cols + 1) * (BOARD.rows + 1) // 2  # plate + black squares
    assert not model.geom_contype[geoms].any() and not model.geom_conaffinity[geoms].any()
    set_board_pose(model, data, None)
    assert detect_corners(cam.render(data), HOST_BOARD) is None
    set_board_pose(model, data, PLACEMENTS[0])
    assert detect_corners(cam.render(data), HOST_BOARD) is not None
    assert 'mocap="true"' in board_xml(BOARD)
    with pytest.raises(ValueError, match="cols \\+ rows must be odd"):
        BoardSpec(8, 6)
    assert BOARD.size == pytest.approx((0.34, 0.25))


def test_board_requests_parse_or_say_what_is_wrong():
    assert parse_pose_request(b'{"pose": null}') is None
    assert parse_pose_request('{"pose": [0.1, 0, 0.003, 0, 0, 15]}') == BoardPlacement(0.1, 0, 0.003, 0, 0, 15)
    for bad, msg in [(b"{nope", "not JSON"), (b'{"pos": null}', 'expected {"pose"'),
                     (b'{"pose": [1, 2]}', "expected [x, y, z, roll, pitch, yaw]"),
                     (b'{"pose": [1, 2, 3, 4, 5, "x"]}', "BoardPlacement.yaw: must be a finite number")]:
        with pytest.raises(ValueError, match=msg.replace("[", "\\[").replace("{", "\\{")):
            parse_pose_request(bad)


def test_frame_delay():
    d = FrameDelay(2)
    assert [d.push(i) for i in range(5)] == [0, 0, 0, 1, 2]
    assert [FrameDelay(0).push(i) for i in range(2)] == [0, 1]


# ----- the MJPEG stream -----------------------------------------------------------------------
def test_mjpeg_stream_to_several_clients_and_snapshot():
    with MjpegServer(quality=80) as srv:
        assert srv.url == f"http://127.0.0.1:{srv.port}/stream.mjpg"
        with pytest.raises(urllib.error.HTTPError) as ei:
            urllib.request.urlopen(f"http://127.0.0.1:{srv.port}/snapshot.jpg", timeout=5)
        assert ei.value.code == 503
        frame = np.zeros((480, 640, 3), np.uint8)
        frame[:, :320] = (200, 40, 40)  # red left half
        srv.publish(frame)
        with urllib.request.urlopen(f"http://127.0.0.1:{srv.port}/snapshot.jpg", timeout=5) as r:
            assert r.headers["Content-Type"] == "image/jpeg"
            snap = cv2.imdecode(np.frombuffer(r.read(), np.uint8), cv2.IMREAD_COLOR)
        assert snap.shape == (480, 640, 3) and abs(int(snap[240, 100, 2]) - 200) < 8  # BGR: red stays red
        caps = [cv2.VideoCapture(srv.url, cv2.CAP_FFMPEG, [cv2.CAP_PROP_OPEN_TIMEOUT_MSEC, 5000,
                                                          cv2.CAP_PROP_READ_TIMEOUT_MSEC, 2000]) for _ in range(2)]
        got = [0, 0]
        for i in range(40):  # the stream opens, then both clients read new frames
            frame[:, :320] = (200, 40, 40 + i)
            srv.publish(frame)
            for j, c in enumerate(caps):
                if c.isOpened():
                    ok, img = c.read()
                    got[j] += bool(ok)
            time.sleep(1 / 30)
            if min(got) >= 10:
                break
        assert min(got) >= 10 and srv.clients == 2 and srv.clients_total == 2 and srv.frames_served >= 20
        assert img.shape == (480, 640, 3)
        for c in caps:
            c.release()
        with pytest.raises(urllib.error.HTTPError) as ei:
            urllib.request.urlopen(f"http://127.0.0.1:{srv.port}/other", timeout=5)
        assert ei.value.code == 404
        with pytest.raises(ValueError, match="expected HxWx3 uint8 RGB"):
            srv.publish(np.zeros((10, 10), np.uint8))


def test_mjpeg_server_binds_loopback_only_unless_told():
    for host in ("0.0.0.0", "192.168.1.20", "example.org"):
        with pytest.raises(ValueError, match=f"refusing to bind '{host}'"):
            MjpegServer(host=host)
    with pytest.raises(ValueError, match="quality must be an integer in \\[1, 100\\]"):
        MjpegServer(quality=0)
