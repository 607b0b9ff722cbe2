"""Planar calibration on the twin's camera, end to end through its MJPEG stream, and the YAML file.

The rig here plays the twin's camera and experimenter channel: a render thread draws the twin
camera (``swim_twin.camera``) at its frame rate with its latency, publishes through
``MjpegServer``, and an HTTP endpoint lays the calibration board at the pose a POST asks for.
``swim-flow calibrate`` runs as a real subprocess against it.
"""

from __future__ import annotations

import json
import math
import socket
import subprocess
import sys
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

import numpy as np
import pytest
import yaml

from swim_hardware.calibration import BoardPose, Calibration, CalibrationError, Checkerboard, table_corners

ROOT = Path(__file__).resolve().parents[2]


class TwinCameraRig:
    """The twin camera + board channel in this process (render thread, MJPEG server, POST /board)."""

    def __init__(self, spec, objects=None, fps: float | None = None) -> None:
        self.spec = spec
        self.fps = fps or spec.fps
        self._pending: list = []
        self._applied = threading.Condition()
        self._generation = 0  # poses applied and rendered
        self._stop = threading.Event()
        self._ready = threading.Event()
        self._error: BaseException | None = None
        self.objects = objects
        from swim_twin.mjpeg import MjpegServer

        self.server = MjpegServer(quality=spec.jpeg_quality)
        self._thread = threading.Thread(target=self._loop, daemon=True)
        self._thread.start()
        if not self._ready.wait(30):
            raise RuntimeError(f"rig did not start: {self._error}")
        if self._error:
            raise self._error
        self.http = ThreadingHTTPServer(("127.0.0.1", 0), self._handler())
        self.http.daemon_threads = True
        threading.Thread(target=self.http.serve_forever, kwargs={"poll_interval": 0.1}, daemon=True).start()

    @property
    def board_url(self) -> str:
        return f"http://127.0.0.1:{self.http.server_address[1]}/board"

    def _loop(self) -> None:
        import mujoco

        from spirob.builder import scene_xml
        from swim_twin.board import set_board_pose
        from swim_twin.camera import FrameDelay, TwinCamera, insert_into_scene

        try:
            model = mujoco.MjModel.from_xml_string(insert_into_scene(scene_xml(self.objects), self.spec))
            data = mujoco.MjData(model)
            mujoco.mj_forward(model, data)
            cam = TwinCamera(model, self.spec, seed=7)
            delay = FrameDelay(self.spec.latency_frames)
        except BaseException as exc:  # noqa: BLE001 - reported by __init__
            self._error = exc
            self._ready.set()
            return
        self._ready.set()
        period, nxt = 1.0 / self.fps, time.monotonic()
        with cam:
            while not self._stop.is_set():
                with self._applied:
                    todo, self._pending = self._pending, []
                for pose in todo:
                    set_board_pose(model, data, pose)
                self.server.publish(delay.push(cam.render(data)))
                if todo:
                    with self._applied:
                        self._generation += len(todo)
                        self._applied.notify_all()
                nxt += period
                time.sleep(max(0.0, nxt - time.monotonic()))

    def place(self, pose) -> None:
        with self._applied:
            target = self._generation + len(self._pending) + 1
            self._pending.append(pose)
            if not self._applied.wait_for(lambda: self._generation >= target, timeout=5):
                raise RuntimeError("the rig did not apply the board pose")

    def _handler(self):
        rig = self

        class Handler(BaseHTTPRequestHandler):
            def log_message(self, *a) -> None:
                pass

            def do_POST(self) -> None:  # noqa: N802
                from swim_twin.board import parse_pose_request

                body = self.rfile.read(int(self.headers.get("Content-Length", 0)))
                try:
                    pose = parse_pose_request(body)
                except ValueError as exc:
                    self._answer(400, {"error": str(exc)})
                    return
                rig.place(pose)
                self._answer(200, {"ok": True})

            def _answer(self, code: int, obj: dict) -> None:
                out = json.dumps(obj).encode()
                self.send_response(code)
                self.send_header("Content-Type", "application/json")
                self.send_header("Content-Length", str(len(out)))
                self.end_headers()
                self.wfile.write(out)

        return Handler

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5)
        self.http.shutdown()
        self.http.server_close()
        self.server.close()


@pytest.fixture(scope="module")
def calibrated(tmp_path_factory):
    """One real `swim-flow calibrate` run on the twin rig (its output and the YAML it wrote)."""
    from swim_twin.camera import TwinCameraSpec

    spec = TwinCameraSpec()
    rig = TwinCameraRig(spec)
    out = tmp_path_factory.mktemp("calib") / "calib.yaml"
    t0 = time.monotonic()
    try:
        r = subprocess.run([sys.executable, "-m", "swim_flow.cli", "calibrate", "--camera", rig.server.url,
                            "--out", str(out), "--board", "9x6", "--square", "0.03", "--views", "15",
                            "--table-pose", "0.12,0.22,0", "--table-pose", "0.30,-0.22,0",
                            "--check-pose", "0.33,0.24,20", "--check-pose", "0.02,-0.24,-15",
                            "--place-board-url", rig.board_url],
                           cwd=ROOT, capture_output=True, text=True, timeout=180)
    finally:
        rig.close()
    return {"run": r, "path": out, "spec": spec, "seconds": time.monotonic() - t0}


def test_calibrate_command_on_the_twin_reaches_the_targets(calibrated):
    r = calibrated["run"]
    assert r.returncode == 0, r.stdout + r.stderr
    assert "view 15/15" in r.stdout and "ABOVE TARGET" not in r.stdout, r.stdout
    cal = Calibration.load(calibrated["path"])
    print(r.stdout, f"calibration took {calibrated['seconds']:.1f} s")
    assert cal.views == 15 and cal.image_size == (640, 480)
    assert cal.rms_px <= 0.5
    assert cal.plane_error_mm["source"] == "check views" and cal.plane_error_mm["points"] == 108
    assert cal.plane_error_mm["mean"] <= 1.0 and cal.plane_error_mm["max"] <= 1.5
    assert f"RMS reprojection error: {cal.rms_px:.3f} px" in r.stdout


def test_recovered_intrinsics_and_pose_are_close_to_the_twin_spec(calibrated):
    from swim_twin.camera import camera_rotation, intrinsics

    spec = calibrated["spec"]
    cal = Calibration.load(calibrated["path"])
    k_true, d_true = intrinsics(spec)
    k = cal.camera_matrix
    assert abs(k[0, 0] - k_true[0, 0]) / k_true[0, 0] < 0.01
    assert np.abs(k[:2, 2] - k_true[:2, 2]).max() < 4.0
    assert abs(cal.dist_coeffs[0] - d_true[0]) < 0.03 and abs(cal.dist_coeffs[1] - d_true[1]) < 0.1
    # what matters: the whole model (lens and pose) puts table points where the true camera sees
    # them, over the whole workspace window. (Comparing undistorted rays alone is not meaningful:
    # a principal point a few px off is compensated by the pose, and it showed 1.5 px "errors" that
    # are not there, more than the true K with no lens model at all.)
    import cv2

    from swim_twin.camera import extrinsics

    rvec, tvec = extrinsics(spec)
    gx, gy = np.meshgrid(np.linspace(-0.10, 0.45, 12), np.linspace(-0.30, 0.30, 13))
    table = np.column_stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)])
    px_true = cv2.projectPoints(table, rvec, tvec, k_true, d_true)[0].reshape(-1, 2)
    err_px = np.linalg.norm(cal.table_to_pixel(table) - px_true, axis=1)
    nolens = np.linalg.norm(cv2.projectPoints(table, rvec, tvec, k_true, np.zeros(5))[0].reshape(-1, 2) - px_true, axis=1)
    print(f"table window through the calibration vs the true camera: mean {err_px.mean():.2f} px, worst "
          f"{err_px.max():.2f} px (the true camera without its lens model: worst {nolens.max():.1f} px)")
    assert err_px.max() < 1.0 and err_px.max() < nolens.max() / 3
    assert np.linalg.norm(cal.camera_position - np.array(spec.position)) < 0.01
    r_err = cv2.Rodrigues(cal.rotation @ camera_rotation(spec))[0]
    assert math.degrees(np.linalg.norm(r_err)) < 0.5


def test_pixel_to_table_maps_object_tops_at_their_height(calibrated):
    """Tops of 20-40 mm tall objects anywhere in the window land within 1.5 mm of the truth when
    unprojected at their height, and several mm off when (wrongly) unprojected at the table."""
    from swim_twin.camera import extrinsics, intrinsics

    spec = calibrated["spec"]
    cal = Calibration.load(calibrated["path"])
    import cv2

    k, d = intrinsics(spec)
    rvec, tvec = extrinsics(spec)
    rng = np.random.default_rng(3)
    xy = np.column_stack([rng.uniform(-0.10, 0.45, 40), rng.uniform(-0.30, 0.30, 40)])
    z = rng.uniform(0.02, 0.04, 40)
    pts = np.column_stack([xy, z])
    px = cv2.projectPoints(pts, rvec, tvec, k, d)[0].reshape(-1, 2)  # where the true camera sees the tops
    err_mm = np.linalg.norm(cal.pixel_to_table(px, z) - xy, axis=1) * 1000
    naive_mm = np.linalg.norm(cal.pixel_to_table(px, 0.0) - xy, axis=1) * 1000
    print(f"object tops: mean {err_mm.mean():.2f} mm max {err_mm.max():.2f} mm; at z=0: mean {naive_mm.mean():.1f} mm")
    assert err_mm.mean() < 1.0 and err_mm.max() < 1.5
    assert naive_mm.mean() > 4.0
    back = cal.table_to_pixel(np.column_stack([cal.pixel_to_table(px, z), z]))
    assert np.abs(back - px).max() < 1e-6


def test_calibrate_api_on_rendered_views_and_too_few_views():
    """``calibrate`` on images (no stream): the deterministic view poses, the homography, and the
    error that names the views where the board was not found."""
    import mujoco

    from spirob.builder import scene_xml
    from swim_hardware.calibration import calibrate
    from swim_hardware.cli import view_poses
    from swim_twin.board import BoardPlacement, set_board_pose
    from swim_twin.camera import TwinCamera, TwinCameraSpec, insert_into_scene

    poses = view_poses(12, (0.36, 0.27), (0.175, 0.0, 0.70), 4 / 3)
    assert poses == view_poses(12, (0.36, 0.27), (0.175, 0.0, 0.70), 4 / 3)  # deterministic
    tilts = [math.degrees(math.acos(BoardPose.of(p).rotation()[2, 2])) for p in poses]
    assert max(tilts) <= 30.01 and min(tilts) >= 14.9 and len({p.yaw for p in poses}) >= 8
    spec = TwinCameraSpec()
    model = mujoco.MjModel.from_xml_string(insert_into_scene(scene_xml(None), spec))
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    board = Checkerboard(9, 6, 0.03)
    flat = [BoardPose(0.12, 0.22, 0.003), BoardPose(0.30, -0.22, 0.003)]
    with TwinCamera(model, spec, seed=5) as cam:
        def shot(pose):
            set_board_pose(model, data, None if pose is None else BoardPlacement(*pose))
            return cam.render(data)

        views = [shot(p) for p in poses]
        tables = [shot(p) for p in flat]
        empty = shot(None)
    cal = calibrate(views, board, tables, flat)
    assert cal.views == 12 and cal.rms_px < 0.5 and cal.plane_error_mm["mean"] < 1.0
    assert cal.plane_error_mm["source"] == "table views"
    import cv2

    uv = np.array([[50.0, 60.0], [320.0, 240.0], [600.0, 420.0]])
    und = cv2.undistortPoints(uv.reshape(-1, 1, 2), cal.camera_matrix, cal.dist_coeffs, P=cal.camera_matrix,
                              criteria=(3, 100, 1e-10)).reshape(-1, 2)
    h = np.column_stack([und, np.ones(3)]) @ cal.homography.T
    np.testing.assert_allclose(h[:, :2] / h[:, 2:], cal.pixel_to_table(uv, 0.0), atol=1e-9)
    with pytest.raises(CalibrationError, match=r"needs >= 3 views .* got 2 \(not found in views \[1\]\)"):
        calibrate([views[0], empty, views[2]], board, tables[0], flat[0], min_views=3)
    with pytest.raises(CalibrationError, match="table view 0: the flat board was not detected"):
        calibrate(views[:3], board, empty, flat[0], min_views=3)


def test_calibrate_by_hand_takes_a_view_when_the_board_rests_somewhere_new(tmp_path):
    """Without --place-board-url: the board moves on its own (every 0.6 s, like a person), the
    command takes views when it rests somewhere new, then asks for each flat placement."""
    from swim_hardware.cli import view_poses
    from swim_twin.board import BoardPlacement
    from swim_twin.camera import TwinCameraSpec

    rig = TwinCameraRig(TwinCameraSpec())
    poses = [BoardPlacement(*p) for p in view_poses(40, (0.36, 0.27), (0.175, 0.0, 0.70), 4 / 3)]
    flats = {"table view 1": BoardPlacement(0.12, 0.22, 0.003, 0, 0, 0),
             "table view 2": BoardPlacement(0.30, -0.22, 0.003, 0, 0, 0)}
    stop = threading.Event()

    def person() -> None:
        for pose in poses:
            if stop.is_set():
                return
            rig.place(pose)
            stop.wait(0.6)

    mover = threading.Thread(target=person, daemon=True)
    mover.start()
    out = tmp_path / "hand.yaml"
    proc = subprocess.Popen([sys.executable, "-m", "swim_flow.cli", "calibrate", "--camera", rig.server.url,
                             "--out", str(out), "--views", "10", "--table-pose", "0.12,0.22,0",
                             "--table-pose", "0.30,-0.22,0"], cwd=ROOT, stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    lines = []
    try:
        for line in proc.stdout:  # universal newlines: the "\r" progress updates arrive as lines
            lines.append(line.rstrip())
            for what, pose in flats.items():
                if f"Lay the board flat for the {what}," in line:
                    stop.set()
                    mover.join()
                    rig.place(pose)
                    proc.stdin.write("\n")
                    proc.stdin.flush()
        rc = proc.wait(timeout=60)
    finally:
        stop.set()
        if proc.poll() is None:
            proc.kill()
        rig.close()
    text = "\n".join(lines)
    assert rc == 0, text + proc.stderr.read()
    assert "view 10/10 taken" in text and "hold still" in text
    cal = Calibration.load(out)
    assert cal.views == 10 and cal.rms_px <= 0.5 and cal.plane_error_mm["source"] == "table views"
    assert abs(cal.camera_matrix[0, 0] - 642.0) < 12


# ----- the YAML file --------------------------------------------------------------------------
def _good(tmp_path: Path) -> tuple[Path, dict]:
    k = np.array([[640.0, 0, 320], [0, 640, 240], [0, 0, 1]])
    cal = Calibration((640, 480), k, np.zeros(5), np.array([3.1, 0.0, 0.0]), np.array([0.0, 0.1, 1.0]),
                      np.eye(3), 0.2, {"mean": 0.3, "max": 0.6, "points": 54, "source": "table view"},
                      {"cols": 9, "rows": 6, "square_m": 0.03}, 12)
    p = cal.save(tmp_path / "good.yaml")
    return p, yaml.safe_load(p.read_text())


def test_save_load_round_trip(tmp_path):
    p, _ = _good(tmp_path)
    cal = Calibration.load(p)
    again = Calibration.load(cal.save(tmp_path / "again.yaml"))
    assert np.array_equal(cal.camera_matrix, again.camera_matrix) and again.plane_error_mm["max"] == 0.6
    uv = np.array([[100.0, 50.0], [600.0, 400.0]])
    np.testing.assert_allclose(again.table_to_pixel(np.column_stack([again.pixel_to_table(uv, 0.02), [0.02, 0.02]])),
                               uv, atol=1e-6)


@pytest.mark.parametrize("edit, key, message", [
    (lambda d: d.pop("camera_matrix"), "camera_matrix", "missing"),
    (lambda d: d.__setitem__("camera_matrix", [[1, 0, 0], [0, 1, 0]]), "camera_matrix", "expected shape 3x3, got 2x3"),
    (lambda d: d.__setitem__("dist_coeffs", [0.1, float("nan"), 0, 0, 0]), "dist_coeffs[1]", "not a finite number"),
    (lambda d: d["table_pose"].__setitem__("tvec", [0, "x", 1]), "table_pose.tvec", "expected numbers"),
    (lambda d: d.__setitem__("version", 2), "version", "not supported"),
    (lambda d: d.__setitem__("image_size", [640]), "image_size", "expected [width, height]"),
    (lambda d: d.__setitem__("colour", 1), "colour", "unknown key"),
])
def test_load_errors_name_file_and_key(tmp_path, edit, key, message):
    p, data = _good(tmp_path)
    edit(data)
    p.write_text(yaml.safe_dump(data))
    with pytest.raises(CalibrationError) as ei:
        Calibration.load(p)
    assert str(p) in str(ei.value) and f"key '{key}'" in str(ei.value) and message in str(ei.value)


def test_load_errors_for_missing_and_corrupt_files(tmp_path):
    with pytest.raises(CalibrationError, match=r"nothere\.yaml: no such calibration file"):
        Calibration.load(tmp_path / "nothere.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("camera_matrix: [1, 2\nrms_px: :\n")
    with pytest.raises(CalibrationError, match=r"bad\.yaml:2: invalid YAML"):
        Calibration.load(bad)
    bad.write_text("- just\n- a list\n")
    with pytest.raises(CalibrationError, match=r"bad\.yaml: expected a mapping"):
        Calibration.load(bad)
    bad.write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(CalibrationError, match=r"bad\.yaml.*not UTF-8"):
        Calibration.load(bad)
    laughs = "a: &a [x, x, x, x, x, x, x, x, x, x]\n" + "".join(
        f"{chr(98 + i)}: &{chr(98 + i)} [{', '.join(['*' + chr(97 + i)] * 10)}]\n" for i in range(8))
    bad.write_text(laughs)
    with pytest.raises(CalibrationError, match=r"bad\.yaml"):
        Calibration.load(bad)


def test_board_frames_of_twin_and_host_agree():
    """The twin's printed board and the host's board model are written independently; they must
    put every corner at the same table point for the same pose."""
    from swim_twin.board import BoardPlacement, BoardSpec, corner_points

    pose = BoardPose(0.2, -0.1, 0.05, 12.0, -25.0, 70.0)
    np.testing.assert_allclose(corner_points(BoardSpec(9, 6, 0.03), BoardPlacement(*pose)),
                               table_corners(Checkerboard(9, 6, 0.03), pose), atol=1e-12)


def test_calibrate_command_usage_errors(tmp_path):
    def run(*extra):
        return subprocess.run([sys.executable, "-m", "swim_flow.cli", "calibrate", "--out", str(tmp_path / "c.yaml"),
                               *extra], cwd=ROOT, capture_output=True, text=True, timeout=60)

    r = run("--camera", "0", "--table-pose", "0.2,0.2", "--board", "9x6")
    assert r.returncode == 2 and "--table-pose '0.2,0.2': expected 3 comma-separated numbers" in r.stderr
    r = run("--camera", "0", "--table-pose", "0.2,0.2,0", "--board", "8x6")
    assert r.returncode == 2 and "one side must have an even and the other an odd" in r.stderr
    r = run("--camera", str(tmp_path / "none.mp4"), "--table-pose", "0.2,0.2,0")
    assert r.returncode == 1 and "no such video file" in r.stderr
    from swim_twin.mjpeg import MjpegServer

    with MjpegServer() as srv:  # a camera, but nobody at the board endpoint
        stop = threading.Event()

        def frames() -> None:
            while not stop.is_set():
                srv.publish(np.full((480, 640, 3), 128, np.uint8))
                stop.wait(1 / 30)

        feeder = threading.Thread(target=frames, daemon=True)
        feeder.start()
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
        r = run("--camera", srv.url, "--table-pose", "0.2,0.2,0", "--place-board-url", f"http://127.0.0.1:{port}/board")
        stop.set()
        feeder.join()  # before the server closes: a publish to a closed server raises in the thread
    assert r.returncode == 1 and f"--place-board-url http://127.0.0.1:{port}/board: request failed" in r.stderr
    assert "Connection refused" in r.stderr
