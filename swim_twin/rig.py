"""The whole twin rig in one process: plant, camera stream, motor controllers, experimenter channel.

What the deployment side can reach is exactly what a real rig offers: JPEG frames on an MJPEG
stream (``camera_url``) and ODrive CANSimple frames on a CAN bus. The experimenter channel
(``experimenter_url``) is the person in the lab: harnesses use it, deployments never do.

Threads: physics (``TwinPlant``, wall clock), camera (renders at the configured rate from a copy
of the physics state, owns the GL context, delays frames by the camera's latency), ODrive device
(CAN), two HTTP servers. ``stats()`` reports each of them.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass
from typing import Any

import mujoco
import numpy as np

from spirob.scene import SceneSpec

from .camera import FrameDelay, TwinCamera, TwinCameraSpec, insert_into_scene
from .config import TwinConfig
from .experimenter import ExperimenterServer
from .mjpeg import MjpegServer
from .plant import TwinPlant


def camera_spec(cfg: TwinConfig, fps: float | None = None) -> TwinCameraSpec:
    """The twin camera of ``cfg``: the nominal mount moved by the frozen pose error."""
    c = TwinConfig.plain(cfg.camera)
    mount = np.asarray(c.pop("mount_m"), dtype=float)
    offset = np.asarray(c.pop("position_offset_m"), dtype=float)
    spec = {
        "width": int(c["width"]), "height": int(c["height"]), "focal_px": c["focal_px"],
        "principal_point": c["principal_point"], "distortion": c["distortion"],
        "position": (mount + offset).tolist(), "rotation_deg": c["tilt_deg"],
        "exposure_gain": c["exposure_gain"], "white_balance": c["white_balance_gain"],
        "noise_sigma": c["noise_sigma"], "jpeg_quality": int(c["jpeg_quality"]),
        "latency_frames": int(round(c["latency_frames"])), "fps": float(fps or c["fps"]),
    }
    return TwinCameraSpec.from_dict(spec, where=f"{cfg.path}: camera")


@dataclass
class CameraStats:
    frames: int = 0
    late: int = 0  # frames started after their slot had passed
    render_s: float = 0.0
    started: float = 0.0

    def as_dict(self) -> dict:
        wall = max(time.monotonic() - self.started, 1e-9) if self.started else 0.0
        return {"frames": self.frames, "late": self.late, "fps": round(self.frames / wall, 2) if wall else 0.0,
                "render_ms": round(1000 * self.render_s / max(self.frames, 1), 2),
                "busy_fraction": round(self.render_s / wall, 4) if wall else 0.0}


class TwinRig:
    """Start with ``TwinRig(cfg, bus, ...).start(spec)``; ``close()`` stops every part."""

    def __init__(self, cfg: TwinConfig, bus: Any, node_ids: tuple[int, ...] = (0, 1), camera_port: int = 0,
                 experimenter_port: int = 0, fps: float | None = None, watchdog_timeout: float = 0.3,
                 seed: int = 0) -> None:
        from .board import BoardPlacement, set_board_pose
        from .odrive_device import ODriveDevice

        self.cfg = cfg
        self.cam_spec = camera_spec(cfg, fps)
        self._board: BoardPlacement | None = None
        self._set_board_pose, self._placement_cls = set_board_pose, BoardPlacement
        self.plant = TwinPlant(cfg, scene_transform=lambda xml: insert_into_scene(xml, self.cam_spec))
        self.stream = MjpegServer(port=camera_port, quality=self.cam_spec.jpeg_quality)
        self.device = ODriveDevice(bus, list(node_ids), self.plant, watchdog_timeout=watchdog_timeout)
        self.node_ids = list(node_ids)
        self._referee_lock = threading.Lock()
        self._final: dict | None = None
        self._referee_epoch = 0
        self.bus = bus
        self.seed = seed
        self.camera_stats = CameraStats()
        self._cam_thread: threading.Thread | None = None
        self._running = threading.Event()
        self._model_version = 0
        self._camera_version = -1  # the model version of the last frame published
        self.camera_error: BaseException | None = None
        self.experimenter = ExperimenterServer({
            ("GET", "/status"): lambda _: self.stats(),
            ("POST", "/layout"): self._on_layout,
            ("POST", "/reset"): self._on_reset,
            ("POST", "/board"): self._on_board,
            ("GET", "/verdict"): lambda _: self.verdict(),
            ("GET", "/truth"): lambda _: self.plant.truth(),
        }, port=experimenter_port)

    # ------------------------------------------------------------------ lifecycle
    def start(self, spec: SceneSpec, placement_seed: int = 0) -> SceneSpec:
        placed = self.layout(spec, placement_seed)
        self.plant.start()
        self.device.start()
        self._running.set()
        self.camera_stats = CameraStats(started=time.monotonic())
        self._cam_thread = threading.Thread(target=self._camera_loop, name="twin-camera", daemon=True)
        self._cam_thread.start()
        threading.Thread(target=self._referee_loop, name="twin-referee", daemon=True).start()
        return placed

    def close(self) -> None:
        self._running.clear()
        try:
            self.device.close()
        finally:
            self.plant.stop()
            if self._cam_thread is not None:
                self._cam_thread.join(timeout=10.0)  # it closes its own GL context
            self.stream.close()
            self.experimenter.close()

    @property
    def camera_url(self) -> str:
        return self.stream.url

    @property
    def experimenter_url(self) -> str:
        return self.experimenter.url

    # ------------------------------------------------------------------ experimenter actions
    def layout(self, spec: SceneSpec, placement_seed: int = 0) -> SceneSpec:
        with self.plant.lock:
            placed = self.plant.layout(spec, placement_seed)
            self._apply_board()
            self._model_version += 1
            version = self._model_version
        self._new_trial()
        if self._running.is_set():  # the person steps back once the camera shows the new layout
            deadline = time.monotonic() + 10.0
            while self._camera_version < version and time.monotonic() < deadline and self.camera_error is None:
                time.sleep(0.01)
        return placed

    def _apply_board(self) -> None:
        self._set_board_pose(self.plant.model, self.plant.env.data, self._board)

    def _on_layout(self, body: dict | None) -> dict:
        if not body or "scene" not in body:
            raise ValueError("layout: body needs 'scene' (a SceneSpec mapping) and optionally 'placement_seed'")
        spec = SceneSpec.from_dict(body["scene"])
        seed = body.get("placement_seed", 0)
        if isinstance(seed, bool) or not isinstance(seed, int):
            raise ValueError(f"layout: placement_seed must be an integer, got {seed!r}")
        return {"placed": self.layout(spec, seed).to_dict()}

    def _on_reset(self, body: dict | None) -> dict:
        with self.plant.lock:
            self.plant.reset()
            self._apply_board()
        self._new_trial()
        return {"ok": True}

    def _on_board(self, body: dict | None) -> dict:
        if not body or "pose" not in body:
            raise ValueError("board: body needs 'pose': [x, y, z, roll, pitch, yaw] (m, deg) or null")
        pose = body["pose"]
        self._board = None if pose is None else self._placement_cls.from_list(pose)
        with self.plant.lock:
            self._apply_board()
        return {"ok": True, "pose": None if self._board is None else self._board.as_list()}

    def verdict(self) -> dict:
        """The referee's verdict on the trial: the final configuration the robot was driven to.

        Success is judged on the final robot configuration (the paper); here that is the last
        moment any motor was still driven (closed loop), sampled at 10 Hz — the pose the robot
        holds at the end of its commands, before the host idles the motors and the body relaxes.
        With no driving since the layout/reset, the configuration now is judged.
        """
        with self._referee_lock:
            final = self._final
        return final if final is not None else {**self._judge(), "judged": "now (the robot was not driven)"}

    def _judge(self) -> dict:
        v = self.plant.verdict()
        return {"success": bool(v.success), "task": v.task.value, "reason": v.reason, "metrics": v.metrics,
                "condition_id": self.plant.spec.condition_id if self.plant.spec else None}

    def _referee_loop(self) -> None:
        from .odrive_device import AxisState

        while self._running.is_set():
            epoch = self._referee_epoch
            if any(self.device.status(n).state is AxisState.CLOSED_LOOP_CONTROL for n in self.node_ids):
                v = {**self._judge(), "judged": "at the end of driving", "time": time.time()}
                with self._referee_lock:
                    if self._referee_epoch == epoch:  # not a sample of the previous trial
                        self._final = v
            time.sleep(0.1)

    def _new_trial(self) -> None:
        with self._referee_lock:
            self._final = None
            self._referee_epoch += 1

    def stats(self) -> dict:
        return {"plant": self.plant.stats.as_dict(), "camera": self.camera_stats.as_dict(),
                "stream": {"published": self.stream.frames_published, "served": self.stream.frames_served,
                           "clients": self.stream.clients},
                "can": self.device.counters(), "condition_id": self.plant.spec.condition_id if self.plant.spec else None,
                "camera_error": None if self.camera_error is None else repr(self.camera_error)}

    # ------------------------------------------------------------------ camera
    def _camera_loop(self) -> None:
        try:
            self._camera_frames()
        except BaseException as exc:  # the node reports it; the stream then stalls like a dead camera
            self.camera_error = exc

    def _camera_frames(self) -> None:
        cam: list[TwinCamera] = []  # the GL context belongs to this thread: always closed here
        try:
            self._render_loop(cam)
        finally:
            for c in cam:
                c.close()

    def _render_loop(self, holder: list[TwinCamera]) -> None:
        period = 1.0 / self.cam_spec.fps
        cam: TwinCamera | None = None
        data: mujoco.MjData | None = None
        version = -1
        delay = FrameDelay(self.cam_spec.latency_frames)
        nxt = time.monotonic()
        while self._running.is_set():
            if version != self._model_version:
                with self.plant.lock:
                    model, version = self.plant.model, self._model_version
                if cam is not None:
                    cam.close()
                    holder.clear()
                cam = TwinCamera(model, self.cam_spec, seed=self.seed)
                holder.append(cam)
                data = mujoco.MjData(model)
            t0 = time.perf_counter()
            with self.plant.lock:  # the copy and the model it is for must match (a layout may intervene)
                if version != self._model_version:
                    continue
                self.plant.copy_state(data)
            mujoco.mj_forward(model, data)
            frame = delay.push(cam.render(data))
            self.stream.publish(frame)
            self._camera_version = version
            self.camera_stats.render_s += time.perf_counter() - t0
            self.camera_stats.frames += 1
            nxt += period
            wait = nxt - time.monotonic()
            if wait > 0:
                time.sleep(wait)
            else:
                self.camera_stats.late += 1
                nxt = time.monotonic()
