"""``swim-flow calibrate``: the one-time planar calibration of the overhead camera.

    swim-flow calibrate --camera 0 --out calib.yaml --table-pose 0.20,0.22,0 --table-pose 0.36,-0.05,90
    swim-flow calibrate --camera http://127.0.0.1:8080/stream.mjpg --out calib.yaml \\
        --table-pose 0.20,0.22,0 --table-pose 0.36,-0.05,90 --check-pose 0.25,-0.25,30 \\
        --place-board-url http://127.0.0.1:8081/board

With ``--place-board-url`` the command places the board itself: it POSTs
``{"pose": [x, y, z, roll, pitch, yaw]}`` (m, degrees, the board frame of
``swim_hardware.calibration``) for a deterministic list of varied poses (tilts up to 30 deg,
spread over the camera window, different yaws), then the flat table pose(s) and any check poses,
and finally ``{"pose": null}``. Several ``--table-pose`` placements are used jointly for the table
pose: one 0.3 m board pins the plane's tilt poorly (in simulation with 0.1 px corner noise, 0.5 mm
mean error 0.45 m away with one placement, 0.07 mm with two). Without it a person moves a printed board: a view is taken
whenever the board is detected, held still and has moved since the last view; the command then
asks for the board to be laid flat at the table pose (and each check pose) and Enter pressed.

Heavy imports (OpenCV) live inside the handler so ``swim-flow --help`` stays fast.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from typing import Any

TARGET_RMS_PX = 0.5
TARGET_PLANE_MM = 1.0


def register(subparsers: Any) -> None:
    """Add the ``calibrate`` command to the swim-flow CLI."""
    p = subparsers.add_parser(
        "calibrate", help="one-time planar camera calibration (Zhang) and table mapping -> YAML",
        description="Calibrate the overhead camera from checkerboard views (cv2.calibrateCamera), then find the "
                    "table's pose from the board lying flat at a known pose (cv2.solvePnP). Prints the RMS "
                    "reprojection error and the table-plane error at known points, writes a calibration YAML.")
    p.add_argument("--camera", required=True, metavar="SOURCE",
                   help='USB index ("0"), stream URL (http://, rtsp://) or video file, as the camera node')
    p.add_argument("--out", required=True, metavar="PATH", help="calibration YAML to write")
    p.add_argument("--board", default="9x6", help="inner corners COLSxROWS (default 9x6)")
    p.add_argument("--square", type=float, default=0.03, help="square side in metres (default 0.03)")
    p.add_argument("--board-thickness", type=float, default=0.003,
                   help="height of the printed face above the table when the board lies flat (m, default 0.003)")
    p.add_argument("--views", type=int, default=15, help="calibration views to take (>= 10, default 15)")
    p.add_argument("--table-pose", action="append", required=True, metavar="X,Y,YAW",
                   help="where the flat board's centre lies on the table (m, m, degrees) for the table mapping; "
                        "repeat it for several placements used jointly (two far apart pin the plane's tilt)")
    p.add_argument("--check-pose", action="append", default=[], metavar="X,Y,YAW",
                   help="further flat placements where the table-plane error is measured (held out); repeatable")
    p.add_argument("--place-board-url", metavar="URL",
                   help='HTTP endpoint that places the board: POST {"pose": [x, y, z, roll, pitch, yaw]} or '
                        '{"pose": null} (the twin\'s experimenter channel); absent on a real rig')
    p.add_argument("--window", default="0.175,0,0.70", metavar="CX,CY,SIDE",
                   help="table window the image height covers (m): where automatic board poses go")
    p.add_argument("--settle", type=float, default=0.15,
                   help="seconds to wait after placing the board, for the camera's latency (default 0.15)")
    p.add_argument("--stall-timeout", type=float, default=2.0, help="camera stall timeout (s)")
    p.add_argument("--free-k3", action="store_true", help="also estimate k3 (default: fixed at 0)")
    p.set_defaults(func=_calibrate)


class UsageError(ValueError):
    pass


def _floats(text: str, n: int, what: str) -> list[float]:
    try:
        vals = [float(v) for v in text.split(",")]
    except ValueError:
        vals = []
    if len(vals) != n or not all(math.isfinite(v) for v in vals):
        raise UsageError(f"{what} {text!r}: expected {n} comma-separated numbers")
    return vals


def view_poses(n: int, board_size: tuple[float, float], window: tuple[float, float, float], aspect: float,
               lift: float = 0.03) -> list:
    """``n`` deterministic, varied board poses that keep the board inside the camera window.

    Spots cycle over the centre, the four corners and the edge midpoints of the window; tilts
    (15-30 deg) turn about golden-angle axes; yaws vary. Each board is raised so that its lowest
    corner is ``lift`` above the table (clear of the robot), and pulled in so that its footprint,
    magnified for its height, stays inside the window (image height = window side).
    """
    import numpy as np

    from swim_hardware.calibration import BoardPose

    cx, cy, side = window
    cam_h = 1.35 * side  # a camera whose image height spans `side` at f ~ 640 px / 480 px sits ~1.35 side high
    w, h = board_size
    spots = [(0, 0), (1, 1), (-1, -1), (1, -1), (-1, 1), (0, 1), (0, -1), (1, 0), (-1, 0)]
    tilts = [30, 25, 20, 30, 15, 25, 30, 20]
    yaws = [0, 20, -20, 35, -35, 10, -10, 90, 80, -80]
    out = []
    for k in range(n):
        sx, sy = spots[k % len(spots)]
        tilt = tilts[k % len(tilts)]
        phi = math.radians(k * 137.508)
        probe = BoardPose(0.0, 0.0, 0.0, tilt * math.cos(phi), tilt * math.sin(phi), yaws[k % len(yaws)])
        rot = probe.rotation()
        outer = np.array([[a * w / 2, b * h / 2, 0.0] for a in (-1, 1) for b in (-1, 1)]) @ rot.T
        z = lift - float(outer[:, 2].min())
        mag = 1.0 / (1.0 - min(z + float(outer[:, 2].max()), 0.5 * cam_h) / cam_h)
        reach_x = max(0.0, side / 2 / mag - float(np.abs(outer[:, 0]).max()) - 0.02)
        reach_y = max(0.0, side * aspect / 2 / mag - float(np.abs(outer[:, 1]).max()) - 0.02)
        out.append(BoardPose(round(cx + sx * reach_x, 4), round(cy + sy * reach_y, 4), round(z, 4),
                             round(probe.roll, 3), round(probe.pitch, 3), probe.yaw))
    return out


def _post_pose(url: str, pose: list[float] | None, timeout: float = 10.0) -> None:
    import urllib.error
    import urllib.request

    body = json.dumps({"pose": pose}).encode()
    req = urllib.request.Request(url, data=body, method="POST", headers={"Content-Type": "application/json"})
    try:
        with urllib.request.urlopen(req, timeout=timeout) as r:
            r.read()
    except urllib.error.HTTPError as exc:
        detail = exc.read().decode(errors="replace").strip()[:200]
        raise RuntimeError(f"--place-board-url {url}: answered HTTP {exc.code} {exc.reason}: {detail}") from None
    except (urllib.error.URLError, OSError) as exc:
        reason = getattr(exc, "reason", exc)
        raise RuntimeError(f"--place-board-url {url}: request failed: {reason}") from None


def _at_rest(a, b, block: int = 16, tol: float = 4.0) -> bool:
    """Two frames show the same scene: no 16x16 block's mean grey level moved by ``tol`` or more
    (sensor noise and JPEG move block means by ~0.2 levels; a moving board by tens)."""
    import cv2
    import numpy as np

    ga = cv2.cvtColor(a, cv2.COLOR_RGB2GRAY).astype(np.float32)
    gb = cv2.cvtColor(b, cv2.COLOR_RGB2GRAY).astype(np.float32)
    h, w = (ga.shape[0] // block) * block, (ga.shape[1] // block) * block
    d = (ga[:h, :w] - gb[:h, :w]).reshape(h // block, block, w // block, block).mean(axis=(1, 3))
    return float(np.abs(d).max()) < tol


def _grab_stable(grabber, board, after: float, tries: int = 6, not_like=None):
    """Accurate corners from a frame captured after ``after`` that matches its predecessor (the
    board is at rest), or None if the board is not seen.

    ``not_like``: corners of the previous view; a board still there is the old pose (the camera
    lags), so wait for the new one.
    """
    import numpy as np

    from swim_hardware.calibration import detect_corners

    time.sleep(max(0.0, after - time.time()))
    seq, prev, misses = 0, None, 0
    while tries > 0 and misses < 3:
        frame = grabber.read(newer_than=seq)
        seq = frame.seq
        if frame.capture_time < after:
            continue
        if prev is None or not _at_rest(prev, frame.rgb):
            prev = frame.rgb
            continue
        prev = frame.rgb
        tries -= 1
        c = detect_corners(frame.rgb, board)
        if c is None:
            misses += 1
            continue
        if not_like is not None and float(np.abs(c - not_like).max()) < 2.0:
            continue
        return c
    return None


def _fmt_pose(p) -> str:
    return (f"x={p.x:.3f} y={p.y:.3f} z={p.z:.3f} roll={p.roll:.1f} pitch={p.pitch:.1f} yaw={p.yaw:.1f}")


def _auto_views(args, grabber, board, n: int, aspect: float) -> list:
    from swim_hardware.calibration import BoardPose

    w = (board.cols + 3) * board.square  # outer size: squares plus a margin of at most one square
    h = (board.rows + 3) * board.square
    window = tuple(_floats(args.window, 3, "--window"))
    views: list = []
    for k, pose in enumerate(view_poses(3 * n, (w, h), window, aspect)):
        if len(views) >= n:
            break
        _post_pose(args.place_board_url, list(pose))
        corners = _grab_stable(grabber, board, time.time() + args.settle, not_like=views[-1] if views else None)
        if corners is None:
            print(f"  pose {k + 1} ({_fmt_pose(pose)}): board not detected, skipped", flush=True)
            continue
        views.append(corners)
        print(f"view {len(views)}/{n}: {_fmt_pose(BoardPose.of(pose))}", flush=True)
    if len(views) < n:
        raise RuntimeError(f"only {len(views)} of {n} views had the whole board detected")
    return views


def _manual_views(args, grabber, board, n: int, move_px: float = 30.0, still_px: float = 1.0) -> list:
    """Views of a hand-held board: taken when it is seen, held still (3 frames) and has moved."""
    import numpy as np

    from swim_hardware.calibration import detect_corners

    print(f"Move the printed {board.cols}x{board.rows} board ({board.square * 1000:.0f} mm squares) through the "
          f"view: tilt it up to ~30 deg, visit the image corners and edges. A view is taken when the board "
          f"is held still and has moved since the last view.", flush=True)
    views, prev, still, seq, shown = [], None, 0, 0, ""
    while len(views) < n:
        f = grabber.read(newer_than=seq)
        seq = f.seq
        c = detect_corners(f.rgb, board, flags=0)  # quick tracking; the view itself is detected accurately
        if c is None:
            prev, still, state = None, 0, "board not seen"
        else:
            still = still + 1 if prev is not None and float(np.abs(c - prev).max()) < still_px else 0
            prev = c
            moved = min((float(np.linalg.norm(c - v, axis=1).mean()) for v in views), default=1e9)
            state = "hold still" if still < 2 else ("move it somewhere new" if moved < move_px else "taking it")
            if still >= 2 and moved >= move_px:
                accurate = detect_corners(f.rgb, board)
                if accurate is not None:
                    views.append(accurate)
                    print(f"\nview {len(views)}/{n} taken", flush=True)
                    shown = ""
                    continue
        if state != shown:  # one line per change, not per frame
            print(f"\r  views {len(views)}/{n}: {state}        ", end="", flush=True)
            shown = state
    return views


def _flat_view(args, grabber, board, pose, what: str, previous=None):
    if args.place_board_url:
        _post_pose(args.place_board_url, list(pose))
    else:
        print(f"Lay the board flat for the {what}, its centre at x={pose.x:.3f} m, y={pose.y:.3f} m, "
              f"yaw={pose.yaw:.1f} deg, then press Enter.", flush=True)
        if not sys.stdin.readline():
            raise RuntimeError(f"{what}: no Enter (standard input closed)")
    corners = _grab_stable(grabber, board, time.time() + args.settle, not_like=previous)
    if corners is None:
        raise RuntimeError(f"{what} ({_fmt_pose(pose)}): the flat board was not detected there "
                           "(or had not moved from the previous view)")
    print(f"{what}: {_fmt_pose(pose)}: {len(corners)} corners", flush=True)
    return corners


def _calibrate(args: argparse.Namespace) -> int:
    try:
        return _run(args)
    except UsageError as exc:
        print(f"swim-flow calibrate: error: {exc}", file=sys.stderr)
        return 2
    except (RuntimeError, ValueError, OSError) as exc:
        print(f"swim-flow calibrate: error: {exc}", file=sys.stderr)
        return 1


def _run(args: argparse.Namespace) -> int:
    from swim_hardware.calibration import BoardPose, Checkerboard, calibrate_corners
    from swim_hardware.camera import FrameGrabber

    try:
        board = Checkerboard.parse(args.board, args.square)
    except ValueError as exc:
        raise UsageError(f"--board/--square: {exc}") from None
    if args.views < 10:
        raise UsageError(f"--views {args.views}: Zhang's method needs at least 10 views here")
    table_poses = [BoardPose(x, y, args.board_thickness, 0.0, 0.0, yaw)
                   for x, y, yaw in (_floats(t, 3, "--table-pose") for t in args.table_pose)]
    check_poses = [BoardPose(x, y, args.board_thickness, 0.0, 0.0, yaw)
                   for x, y, yaw in (_floats(c, 3, "--check-pose") for c in args.check_pose)]
    _floats(args.window, 3, "--window")

    grabber = FrameGrabber(args.camera, stall_timeout_s=args.stall_timeout)
    try:
        first = grabber.read()
        h, w = first.rgb.shape[:2]
        print(f"camera {args.camera}: {w}x{h}", flush=True)
        try:
            if args.place_board_url:
                views = _auto_views(args, grabber, board, args.views, w / h)
            else:
                views = _manual_views(args, grabber, board, args.views)
            flats: list = []
            for i, p in enumerate(table_poses + check_poses):
                what = f"table view {i + 1}" if i < len(table_poses) else f"check view {i + 1 - len(table_poses)}"
                flats.append(_flat_view(args, grabber, board, p, what, flats[-1] if flats else views[-1]))
            tables, checks = flats[:len(table_poses)], list(zip(flats[len(table_poses):], check_poses))
        finally:
            if args.place_board_url:
                try:
                    _post_pose(args.place_board_url, None)
                except RuntimeError as exc:
                    print(f"warning: could not take the board away: {exc}", file=sys.stderr)
    finally:
        grabber.close()
    cal = calibrate_corners(views, (w, h), board, tables, table_poses, checks, fix_k3=not args.free_k3)
    k, d = cal.camera_matrix, cal.dist_coeffs
    print(f"fx={k[0, 0]:.2f} fy={k[1, 1]:.2f} cx={k[0, 2]:.2f} cy={k[1, 2]:.2f} px; dist (k1 k2 p1 p2 k3) = "
          + " ".join(f"{v:.5f}" for v in d))
    print(f"camera at x={cal.camera_position[0]:.4f} y={cal.camera_position[1]:.4f} "
          f"z={cal.camera_position[2]:.4f} m (table frame)")
    ok_rms = cal.rms_px <= TARGET_RMS_PX
    pe = cal.plane_error_mm
    ok_plane = pe["mean"] <= TARGET_PLANE_MM
    print(f"RMS reprojection error: {cal.rms_px:.3f} px over {cal.views} views "
          f"(target <= {TARGET_RMS_PX}){'' if ok_rms else '  ABOVE TARGET'}")
    print(f"table-plane error at {pe['points']} known points ({pe['source']}): mean {pe['mean']:.3f} mm, "
          f"max {pe['max']:.3f} mm (target mean <= {TARGET_PLANE_MM} mm){'' if ok_plane else '  ABOVE TARGET'}")
    path = cal.save(args.out)
    print(f"wrote {path}")
    return 0
