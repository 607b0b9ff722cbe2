"""Twin benchmark: real-time headroom, CAN round trip, camera frame age, calibration on the twin.

Run by hand (not part of the test suite; a default run takes about 3 minutes):

    MUJOCO_GL=egl .venv/bin/python benchmarks/twin.py [--seconds 10] [--json out.json]
        [--only headroom,can,age,calibration] [--rates 30,20,15,10] [--windows 3] [--no-margin]
        [--control-fps 1] [--trials 6] [--count 200] [--gap-ms 5]

Figures (one function each; every one prints its own table, a summary table closes the run):

1. ``headroom``: a ``TwinRig`` in this process, its CAN bus a listening ``swim_zenoh`` bus, a host
   ``TorqueDriver`` in a separate process arming the two axes and sending torques at 10 Hz, and an
   MJPEG client (``FrameGrabber``, decoding every frame as the camera node does) in another. Over
   ``--seconds`` of wall time: headroom = wall / (physics busy_s + camera render_s) — both the
   rig's own wall-clock bookkeeping (``PlantStats``, ``CameraStats``) summed as if on one core,
   target >= 2x at 30 Hz — plus the same from the CPU time of those threads (``/proc`` per thread;
   Mesa's llvmpipe render threads count as the camera's), the twin process's whole CPU time,
   overruns, lost time, achieved fps and late frames. The rates of ``--rates`` are tried from
   the highest down until one reaches 2x in every window; that one is the recommendation for this
   machine, and the next lower rate is run too to show the margin (``--no-margin``: not). A
   control run with the camera at ``--control-fps`` (1 Hz: nearly off) shows how many overruns the
   machine's other load causes by itself. A per-frame cost breakdown of the camera (pinhole
   render, lens + exposure + noise, JPEG), one thread without physics, follows.
2. ``can``: RTR Get_Encoder_Estimates -> reply round trip to an ``ODriveDevice`` (its cyclic
   encoder frames off, so the only encoder frames are replies) over the cross-process
   ``swim_zenoh`` bus (device in another process) and over python-can's in-process ``virtual``
   bus, interleaved ABBA; medians over trials of p50/p99 with min-max, and the paired ratio.
3. ``age``: a dataflow of three processes — a twin node (``bench_nodes/marked_twin.py``: the
   unchanged ``TwinRig``, with each render's number stamped into the image as 8x8 blocks and the
   state / publish wall times logged), the built-in ``camera`` node reading its MJPEG stream, and
   ``bench_nodes/frame_age_sink.py`` reading the marker back. The age of a frame at the camera
   node = its FrameGrabber capture time - the time the twin copied the physics state it shows,
   split into the camera's configured latency (latency_frames / fps), render + JPEG, and
   transport + decode (publish -> capture).
4. ``calibration``: ``swim-flow calibrate`` as a subprocess against a ``TwinRig`` (empty packing
   scene laid out first through the experimenter channel), two flat table poses clear of the
   robot, two held-out check poses; RMS (target <= 0.5 px) and table-plane error (target mean
   <= 1 mm) parsed from its output, and the recovered camera compared with the twin's truth.

The machine is a shared 2-core box: every figure says what the load was (load average and the
cores busy during the window from ``/proc/stat``, split into this benchmark's processes and the
rest). One trial moves by tens of percent with the load, hence medians and interleaving.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import resource
import subprocess
import sys
import tempfile
import textwrap
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(ROOT))

TARGET_HEADROOM = 2.0
COMMAND_HZ = 10.0
TARGET_RMS_PX = 0.5
TARGET_PLANE_MM = 1.0
# bars of this benchmark's own (no issue target): the CAN round trip well inside one encoder
# period of the ODrive (10 ms); the stream adding less than one 30 Hz frame period
BAR_CAN_P99_MS = 10.0
BAR_AGE_TRANSPORT_P99_MS = 1000.0 / 30

FIGURES = ("headroom", "can", "age", "calibration")

# ----- helper processes (written to a temporary file, run with this interpreter) ----------------
HELPER = r'''
import json, math, os, sys, threading, time
sys.path.insert(0, os.environ["BENCH_ROOT"])
role, out = sys.argv[1], sys.argv[-1]
stop = threading.Event()
def watch_stdin():
    sys.stdin.read()  # the benchmark closes our stdin to stop us
    stop.set()
threading.Thread(target=watch_stdin, daemon=True).start()

if role == "driver":  # host side: TorqueDriver on the cross-process bus, torques at 10 Hz
    import can
    from swim_hardware.odrive.driver import DriverConfig, TorqueDriver
    ep, hz = sys.argv[2], float(sys.argv[3])
    bus = can.Bus(interface="swim_zenoh", channel="twin", endpoint=ep)
    drv = TorqueDriver(bus, DriverConfig())
    res = {"sent": 0, "late_ticks": 0, "max_tick_lateness_ms": 0.0, "fault": None}
    try:
        drv.arm(timeout=20.0)
        print("ready", flush=True)
        period, t0 = 1.0 / hz, time.monotonic()
        nxt = t0
        while not stop.is_set():
            t = time.monotonic() - t0
            drv.send_torques([0.03 + 0.05 * (1 + math.sin(2 * math.pi * 0.2 * t)),
                              0.03 + 0.05 * (1 + math.cos(2 * math.pi * 0.2 * t))])
            res["sent"] += 1
            nxt += period
            lateness = time.monotonic() - nxt
            if lateness > 0:
                res["late_ticks"] += 1
                res["max_tick_lateness_ms"] = max(res["max_tick_lateness_ms"], 1000 * lateness)
                nxt = time.monotonic()
            else:
                stop.wait(-lateness)
    except Exception as exc:
        res["fault"] = f"{type(exc).__name__}: {exc}"
        print("ready", flush=True)
    res["fault"] = res["fault"] or drv.fault
    res["status"] = drv.status()
    drv.idle(); drv.close(); bus.shutdown()
    json.dump(res, open(out, "w"))

elif role == "client":  # a camera consumer: FrameGrabber decodes every frame of the MJPEG stream
    from swim_hardware.camera import FrameGrabber
    g = FrameGrabber(sys.argv[2], stall_timeout_s=2.0, open_timeout_s=20.0)
    seq, t_first, err = 0, None, None
    try:
        while not stop.is_set():
            f = g.read(timeout=0.5, newer_than=seq)
            if f is None:
                continue
            if t_first is None:
                t_first = time.monotonic()
                print("ready", flush=True)
            seq = f.seq
    except Exception as exc:
        err = f"{type(exc).__name__}: {exc}"
        print("ready", flush=True)
    g.close()
    json.dump({"frames_decoded": seq, "error": err}, open(out, "w"))

elif role == "device":  # the motor controllers alone, on a listening swim_zenoh bus
    import can
    from swim_twin.odrive_device import ODriveDevice
    class StubPlant:
        def set_motor_torque(self, axis, torque): pass
        def motor_state(self, axis): return (0.0, 0.0)
    bus = can.Bus(interface="swim_zenoh", channel="rtt", endpoint=sys.argv[2], listen=True)
    dev = ODriveDevice(bus, [0], StubPlant(), encoder_period=3600.0, enable_watchdog=False).start()
    print("ready", flush=True)
    stop.wait()
    c = dev.counters()
    dev.close(); bus.shutdown()
    json.dump(c, open(out, "w"))
'''


class Helper:
    """One helper process (role driver / client / device); ``stop()`` closes its stdin, reads its JSON."""

    def __init__(self, tmp: Path, role: str, *args: str) -> None:
        script = tmp / "helper.py"
        if not script.exists():
            script.write_text(HELPER)
        self.out = tmp / f"{role}-{time.monotonic_ns()}.json"
        self.role = role
        env = {**os.environ, "BENCH_ROOT": str(ROOT)}
        self.proc = subprocess.Popen([sys.executable, str(script), role, *args, str(self.out)], cwd=ROOT, env=env,
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        self._ready = threading.Event()
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            if line.strip() == "ready":
                self._ready.set()

    def wait_ready(self, timeout: float) -> None:
        if not self._ready.wait(timeout):
            self.proc.kill()
            raise SystemExit(f"benchmark helper '{self.role}' did not come up within {timeout:g} s")

    def stop(self, timeout: float = 15.0) -> dict:
        try:
            self.proc.stdin.close()
        except OSError:
            pass
        try:
            self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        return json.loads(self.out.read_text()) if self.out.exists() else {"error": f"exit {self.proc.returncode}"}


# ----- load accounting -----------------------------------------------------------------------------
CLK = os.sysconf("SC_CLK_TCK")


def _stat_fields(path: str) -> list[str] | None:
    try:
        text = open(path).read()
    except OSError:
        return None
    return text[text.rindex(")") + 2:].split()  # after "pid (comm) "


def proc_cpu(pid: int | str = "self") -> float:
    """utime + stime of a process (all its threads), s."""
    f = _stat_fields(f"/proc/{pid}/stat")
    return (int(f[11]) + int(f[12])) / CLK if f else 0.0


def thread_cpu() -> dict[str, float]:
    """CPU time (s) of this process's threads grouped by role (Python names; Mesa's render threads)."""
    names = {t.native_id: t.name for t in threading.enumerate()}
    out: dict[str, float] = {}
    for tid in os.listdir("/proc/self/task"):
        f = _stat_fields(f"/proc/self/task/{tid}/stat")
        if f is None:
            continue
        try:
            comm = open(f"/proc/self/task/{tid}/comm").read().strip()
        except OSError:
            comm = "?"
        name = names.get(int(tid), comm)
        if name == "twin-camera" or comm.startswith("llvmpipe"):
            group = "camera (+llvmpipe)"
        elif name == "twin-physics":
            group = "physics"
        elif name == "odrive-device":
            group = "CAN device"
        elif name == "mjpeg-server" or "process_request_thread" in name or name == "experimenter":
            group = "HTTP (stream)"
        elif name in ("MainThread",):
            group = "benchmark main"
        else:
            group = "zenoh / other"
        out[group] = out.get(group, 0.0) + (int(f[11]) + int(f[12])) / CLK
    return out


class TreeCpu:
    """CPU time of a process and all its descendants, sampled from /proc while they run (a launcher's
    node processes are not always reaped into RUSAGE_CHILDREN)."""

    def __init__(self, root: int, period: float = 0.2) -> None:
        self.root, self.period = root, period
        self.cpu: dict[int, float] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, daemon=True)
        self._thread.start()

    def _loop(self) -> None:
        while not self._stop.is_set():
            self.sample()
            self._stop.wait(self.period)

    def sample(self) -> None:
        parent: dict[int, int] = {}
        for d in filter(str.isdigit, os.listdir("/proc")):
            f = _stat_fields(f"/proc/{d}/stat")
            if f:
                parent[int(d)] = int(f[1])
        tree, grew = {self.root}, True
        while grew:
            more = {p for p, pp in parent.items() if pp in tree and p not in tree}
            tree |= more
            grew = bool(more)
        for pid in tree:
            c = proc_cpu(pid)
            if c:
                self.cpu[pid] = max(self.cpu.get(pid, 0.0), c)

    def stop(self) -> float:
        self._stop.set()
        self._thread.join(1.0)
        return sum(self.cpu.values())


class Load:
    """Machine load over a window: cores busy (from /proc/stat) and the share of given processes."""

    def __init__(self, pids: tuple = ("self",)) -> None:
        self.pids = pids
        self.load0 = os.getloadavg()
        self.t0 = time.monotonic()
        self.cpu0 = self._cpu()
        self.own0 = sum(proc_cpu(p) for p in pids)

    @staticmethod
    def _cpu() -> tuple[int, int]:
        vals = [int(v) for v in open("/proc/stat").readline().split()[1:]]
        return vals[3] + vals[4], sum(vals[:8])  # idle + iowait, total (guest counted in user)

    def end(self, extra_own_s: float = 0.0) -> dict:
        idle1, total1 = self._cpu()
        wall = time.monotonic() - self.t0
        d_idle, d_total = idle1 - self.cpu0[0], total1 - self.cpu0[1]
        busy = (1 - d_idle / d_total) * os.cpu_count() if d_total else float("nan")
        own = sum(proc_cpu(p) for p in self.pids) - self.own0 + extra_own_s
        return {"loadavg_start": round(self.load0[0], 2), "loadavg_end": round(os.getloadavg()[0], 2),
                "cores_busy": round(busy, 2), "ours_cores": round(own / wall, 2),
                "others_cores": round(busy - own / wall, 2), "wall_s": round(wall, 2)}


def load_text(ld: dict) -> str:
    return (f"load avg {ld['loadavg_start']:.1f}->{ld['loadavg_end']:.1f}; cores busy {ld['cores_busy']:.2f} "
            f"of {os.cpu_count()} (this benchmark {ld['ours_cores']:.2f}, others {ld['others_cores']:.2f})")


def pct(v, q: float) -> float:
    return float(np.percentile(np.asarray(v, float), q)) if len(v) else float("nan")


def _med(vals) -> tuple[float, float, float]:
    v = np.asarray(vals, float)
    return float(np.median(v)), float(v.min()), float(v.max())


def verdict(ok: bool) -> str:
    return "PASS" if ok else "MISS"


def _scene():
    from spirob.sampling import get_condition

    return get_condition("grasping", "test", 0)


# ----- figure 1: headroom ---------------------------------------------------------------------
def _rig_snapshot(rig) -> dict:
    p, c = rig.plant.stats, rig.camera_stats
    return {"t": time.monotonic(), "busy": p.busy_s, "overruns": p.overruns, "lost": p.lost_s, "steps": p.steps,
            "wakeups": p.wakeups, "render": c.render_s, "frames": c.frames, "late": c.late,
            "served": rig.stream.frames_served, "can_rx": rig.device.counters()["received"],
            "threads": thread_cpu(), "proc": time.process_time()}


def _window(s0: dict, s1: dict, load: dict) -> dict:
    """Headroom figures between two snapshots of the rig."""
    wall = s1["t"] - s0["t"]
    d = {k: s1[k] - s0[k] for k in s0 if k != "threads"}
    th = {k: s1["threads"].get(k, 0.0) - s0["threads"].get(k, 0.0) for k in s1["threads"]}
    rt_cpu = th.get("physics", 0.0) + th.get("camera (+llvmpipe)", 0.0)
    work = d["busy"] + d["render"]
    return {
        "wall_s": round(wall, 2), "physics_busy_fraction": d["busy"] / wall, "camera_busy_fraction": d["render"] / wall,
        "headroom": wall / work if work else float("inf"), "headroom_cpu": wall / rt_cpu if rt_cpu else float("inf"),
        "process_cpu_cores": d["proc"] / wall,
        "threads_cpu_cores": {k: round(v / wall, 3) for k, v in sorted(th.items(), key=lambda kv: -kv[1])},
        "overruns": d["overruns"], "lost_s": d["lost"], "lost_fraction": d["lost"] / wall,
        "sim_over_wall": d["steps"] * 0.002 / wall, "wakeups_per_s": d["wakeups"] / wall,
        "fps": d["frames"] / wall, "late": d["late"], "late_fraction": d["late"] / max(d["frames"], 1),
        "render_ms": 1000 * d["render"] / max(d["frames"], 1), "served_fps": d["served"] / wall,
        "can_rx_per_s": d["can_rx"] / wall, "load": load,
    }


def headroom_once(fps: float, seconds: float, windows: int, tmp: Path) -> dict:
    """One rig at camera rate ``fps`` under a 10 Hz host driver and an MJPEG client, ``windows`` windows."""
    import can

    from swim_flow.transport import free_port
    from swim_twin.config import load
    from swim_twin.rig import TwinRig

    ep = f"tcp/127.0.0.1:{free_port()}"
    bus = can.Bus(interface="swim_zenoh", channel="twin", endpoint=ep, listen=True)
    rig = TwinRig(load(), bus, fps=fps)
    helpers: list[Helper] = []
    try:
        rig.start(_scene())
        helpers = [Helper(tmp, "driver", ep, str(COMMAND_HZ)), Helper(tmp, "client", rig.camera_url)]
        for h in helpers:
            h.wait_ready(40)
        time.sleep(1.0)  # past arming and the first frames
        pids = ("self", *(h.proc.pid for h in helpers))
        snaps, loads, ld_all = [_rig_snapshot(rig)], [], Load(pids)
        for _ in range(windows):
            ld = Load(pids)
            time.sleep(seconds / windows)
            loads.append(ld.end())
            snaps.append(_rig_snapshot(rig))
        overall_load = ld_all.end()
        camera_error = rig.camera_error
    finally:
        results = [h.stop() for h in helpers]
        rig.close()
        bus.shutdown()
    drv, cli = (results + [{}, {}])[:2]
    out = _window(snaps[0], snaps[-1], overall_load)
    out["windows"] = [_window(a, b, ld) for a, b, ld in zip(snaps, snaps[1:], loads)]
    out["headroom_min"] = min(w["headroom"] for w in out["windows"])
    out["headroom_max"] = max(w["headroom"] for w in out["windows"])
    out.update({"fps_target": fps, "camera_error": None if camera_error is None else repr(camera_error),
                "driver": {k: drv.get(k) for k in ("sent", "late_ticks", "max_tick_lateness_ms", "fault")},
                "client": cli})
    return out


def camera_breakdown(frames: int = 30) -> dict:
    """Per-frame cost of the twin camera's stages, one thread, no physics running (ms, median)."""
    import cv2
    import mujoco

    from swim_twin.camera import TwinCamera, insert_into_scene
    from swim_twin.config import load
    from swim_twin.plant import TwinPlant
    from swim_twin.rig import camera_spec

    cfg = load()
    spec = camera_spec(cfg)
    plant = TwinPlant(cfg, scene_transform=lambda xml: insert_into_scene(xml, spec))
    plant.layout(_scene())
    data = mujoco.MjData(plant.model)
    t = {"state copy + mj_forward": [], "pinhole render (GL)": [], "lens + exposure + noise": [], "JPEG encode": []}
    with TwinCamera(plant.model, spec) as cam:
        for i in range(frames + 3):
            a = time.perf_counter()
            plant.copy_state(data)
            mujoco.mj_forward(plant.model, data)
            b = time.perf_counter()
            cam.render_pinhole(data)
            c = time.perf_counter()
            img = cam.render(data)  # pinhole again + post-processing
            d = time.perf_counter()
            cv2.imencode(".jpg", img[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, spec.jpeg_quality])
            e = time.perf_counter()
            if i >= 3:
                t["state copy + mj_forward"].append(b - a)
                t["pinhole render (GL)"].append(c - b)
                t["lens + exposure + noise"].append(max(0.0, (d - c) - (c - b)))
                t["JPEG encode"].append(e - d)
    out = {k: 1000 * float(np.median(v)) for k, v in t.items()}
    out["total"] = sum(out.values())
    return out


def fig_headroom(a, tmp: Path) -> dict:
    rates = [float(r) for r in a.rates.split(",")]
    print(f"\n== 1. wall-clock headroom of the twin: {COMMAND_HZ:g} Hz commands (TorqueDriver, another process) + "
          f"camera (MJPEG client, another process), {a.seconds:g} s per rate in {a.windows} windows", flush=True)
    runs, recommended = [], None
    for i, fps in enumerate(rates):
        if recommended is not None and (not a.margin or i > rates.index(recommended) + 1):
            break
        r = headroom_once(fps, a.seconds, a.windows, tmp)
        r["margin"] = recommended is not None  # one rate below the recommendation, to show the margin
        runs.append(r)
        print(f"  {fps:g} Hz{' (margin)' if r['margin'] else ''}: headroom {r['headroom']:.2f}x (windows "
              f"{r['headroom_min']:.2f}-{r['headroom_max']:.2f}), {r['fps']:.1f} fps, {r['overruns']} overruns, "
              f"{load_text(r['load'])}", flush=True)
        if recommended is None and r["headroom_min"] >= TARGET_HEADROOM:  # sustained: in every window
            recommended = fps
    if a.control_fps:
        # the camera nearly off: what is left of the overruns is the machine's doing, not the camera's
        r = headroom_once(a.control_fps, a.seconds, a.windows, tmp)
        r["control"] = True
        runs.append(r)
        print(f"  {a.control_fps:g} Hz (control, camera nearly off): headroom {r['headroom']:.2f}x, "
              f"{r['overruns']} overruns, {load_text(r['load'])}", flush=True)
    print(f"\n  {'camera Hz':<10}{'headroom (windows)':>20}{'CPU hdrm':>9}{'phys':>6}{'cam':>6}{'proc':>6}"
          f"{'fps':>6}{'late':>5}{'frame ms':>9}{'overruns':>9}{'lost s':>7}{'sim/wall':>9}{'others':>7}  target >= "
          f"{TARGET_HEADROOM:g}x")
    for r in runs:
        label = f"{r['fps_target']:g}" + (" (ctl)" if r.get("control") else " (mrg)" if r.get("margin") else "")
        mark = "(control)" if r.get("control") else verdict(r["headroom"] >= TARGET_HEADROOM)
        if not r.get("control") and r["headroom"] >= TARGET_HEADROOM > r["headroom_min"]:
            mark += " (not in every window)"
        hw = f"{r['headroom']:.2f}x ({r['headroom_min']:.2f}-{r['headroom_max']:.2f})"
        print(f"  {label:<10}{hw:>20}{r['headroom_cpu']:>8.2f}x{r['physics_busy_fraction']:>6.2f}"
              f"{r['camera_busy_fraction']:>6.2f}{r['process_cpu_cores']:>6.2f}{r['fps']:>6.1f}{r['late']:>5d}"
              f"{r['render_ms']:>9.1f}{r['overruns']:>9d}{r['lost_s']:>7.3f}{r['sim_over_wall']:>9.3f}"
              f"{r['load']['others_cores']:>7.2f}  {mark}")
    print("  headroom = wall / (physics busy_s + camera render_s): the rig's own wall-clock bookkeeping (PlantStats,\n"
          "  CameraStats), summed as if on one core; CPU hdrm = wall / CPU time of the physics and camera threads\n"
          "  (Mesa llvmpipe threads included); phys / cam = busy fractions; proc = cores used by the whole twin process;\n"
          "  frame ms = camera thread time per frame (state copy, render, JPEG); others = cores busy outside this benchmark;\n"
          "  (mrg) = the rate below the recommended one, run to show the margin; (ctl) = the control run")
    for r in runs:
        threads = ", ".join(f"{k} {v:.2f}" for k, v in r["threads_cpu_cores"].items())
        d, ws = r["driver"], r["windows"]
        hw = " / ".join(f"{w['headroom']:.2f}" for w in ws)
        ow = " / ".join(str(w["overruns"]) for w in ws)
        lw = " / ".join(f"{w['load']['others_cores']:.2f}" for w in ws)
        print(f"  {r['fps_target']:g} Hz: by window: headroom {hw}, overruns {ow}, others' cores {lw}")
        print(f"    CPU cores by thread of the twin process: {threads}")
        print(f"    host driver: {d['sent']} torque commands, {d['late_ticks']} late ticks "
              f"(max {d['max_tick_lateness_ms'] or 0:.1f} ms), fault {d['fault']}; client decoded "
              f"{r['client'].get('frames_decoded')} frames ({r['served_fps']:.1f} fps served), "
              f"error {r['client'].get('error')}; {r['can_rx_per_s']:.0f} CAN frames/s in; {load_text(r['load'])}")
    bd = camera_breakdown()
    print("  camera cost per frame, one thread, no physics (ms, median of 30): "
          + ", ".join(f"{k} {v:.1f}" for k, v in bd.items()))
    if recommended is None:
        print(f"  no rate of {rates} kept {TARGET_HEADROOM:g}x in every window: recommend the lowest tried, "
              f"{rates[-1]:g} Hz, and look at the load", flush=True)
    else:
        print(f"  recommended camera rate on this machine: {recommended:g} Hz (the highest tried with >= "
              f"{TARGET_HEADROOM:g}x headroom in every window)", flush=True)
    return {"runs": runs, "recommended_fps": recommended, "camera_breakdown_ms": bd}


# ----- figure 2: CAN round trip -------------------------------------------------------------
class StubPlant:
    def set_motor_torque(self, axis: int, torque: float) -> None:
        pass

    def motor_state(self, axis: int) -> tuple[float, float]:
        return 0.0, 0.0


def _round_trips(bus, count: int, gap_s: float) -> tuple[list[float], int]:
    """``count`` RTR Get_Encoder_Estimates -> reply times (ms) on node 0; and how many got no reply."""
    from swim_hardware.odrive import protocol as P

    req = P.encode(0, "Get_Encoder_Estimates")
    arb = P.arbitration_id(0, "Get_Encoder_Estimates")
    rtt, lost = [], 0
    for _ in range(count):
        while bus.recv(timeout=0) is not None:  # heartbeats that came meanwhile
            pass
        t0 = time.perf_counter()
        bus.send(req)
        deadline = t0 + 0.5
        while True:
            m = bus.recv(timeout=max(0.0, deadline - time.perf_counter()))
            if m is None:
                lost += 1
                break
            if m.arbitration_id == arb and not m.is_remote_frame:
                rtt.append(1000 * (time.perf_counter() - t0))
                break
        time.sleep(gap_s)
    return rtt, lost


def _wait_heartbeat(bus, timeout: float) -> None:
    from swim_hardware.odrive import protocol as P

    hb = P.arbitration_id(0, "Heartbeat")
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        m = bus.recv(timeout=0.2)
        if m is not None and m.arbitration_id == hb:
            return
    raise SystemExit(f"no heartbeat from the ODrive device within {timeout:g} s")


def fig_can(a, tmp: Path) -> dict:
    import can

    from swim_flow.transport import free_port
    from swim_twin.odrive_device import ODriveDevice

    print(f"\n== 2. CAN command -> reply round trip (RTR Get_Encoder_Estimates -> reply from an ODriveDevice), "
          f"{a.trials} trials x {a.count} round trips, ABBA", flush=True)
    # in-process virtual bus: the device thread and the host in this process
    vch = f"bench-rtt-{os.getpid()}"
    vdev_bus, vhost = can.Bus(interface="virtual", channel=vch), can.Bus(interface="virtual", channel=vch)
    vdev = ODriveDevice(vdev_bus, [0], StubPlant(), encoder_period=3600.0, enable_watchdog=False).start()
    # cross-process swim_zenoh: the device in another process (listening, as the twin does)
    ep = f"tcp/127.0.0.1:{free_port()}"
    dev = Helper(tmp, "device", ep)
    dev.wait_ready(40)
    ld = Load(("self", dev.proc.pid))
    zhost = can.Bus(interface="swim_zenoh", channel="rtt", endpoint=ep)
    res: dict[str, list[dict]] = {"virtual": [], "swim_zenoh": []}
    try:
        _wait_heartbeat(vhost, 5)
        _wait_heartbeat(zhost, 20)
        buses = {"virtual": vhost, "swim_zenoh": zhost}
        for b in buses.values():
            _round_trips(b, 10, 0.005)  # warm-up
        for t in range(a.trials):
            order = ("virtual", "swim_zenoh") if t % 2 == 0 else ("swim_zenoh", "virtual")
            for impl in order:
                rtt, lost = _round_trips(buses[impl], a.count, a.gap_ms / 1000)
                res[impl].append({"p50": pct(rtt, 50), "p99": pct(rtt, 99), "max": max(rtt), "n": len(rtt),
                                  "lost": lost})
            v, z = res["virtual"][-1], res["swim_zenoh"][-1]
            print(f"  trial {t + 1}/{a.trials}: virtual p50 {v['p50']:.3f} p99 {v['p99']:.3f} ms; swim_zenoh p50 "
                  f"{z['p50']:.3f} p99 {z['p99']:.3f} ms; ratio p50 {z['p50'] / v['p50']:.1f}", flush=True)
    finally:
        zhost.shutdown()
        dev_counters = dev.stop()
        vdev.close()
        vdev_bus.shutdown()
        vhost.shutdown()
    lds = ld.end()
    ratios = [z["p50"] / v["p50"] for v, z in zip(res["virtual"], res["swim_zenoh"])]
    ratios99 = [z["p99"] / v["p99"] for v, z in zip(res["virtual"], res["swim_zenoh"])]
    print(f"\n  {'bus':<12}{'p50 ms (min-max)':>24}{'p99 ms (min-max)':>24}{'lost':>6}  bar (ours)")
    summary = {}
    for impl, rows in res.items():
        p50, p99 = _med([r["p50"] for r in rows]), _med([r["p99"] for r in rows])
        lost = sum(r["lost"] for r in rows)
        bar = f"p99 < {BAR_CAN_P99_MS:g} ms {verdict(p99[0] < BAR_CAN_P99_MS)}" if impl == "swim_zenoh" else "(reference)"
        print(f"  {impl:<12}{p50[0]:>9.3f} ({p50[1]:.3f}-{p50[2]:.3f}){p99[0]:>10.3f} ({p99[1]:.3f}-{p99[2]:.3f})"
              f"{lost:>6d}  {bar}")
        summary[impl] = {"p50": p50, "p99": p99, "lost": lost, "trials": rows}
    r50, r99 = _med(ratios), _med(ratios99)
    print(f"  ratio swim_zenoh/virtual (median of paired trials): p50 {r50[0]:.1f} (spread {r50[1]:.1f}-{r50[2]:.1f}), "
          f"p99 {r99[0]:.1f} (spread {r99[1]:.1f}-{r99[2]:.1f})")
    print(f"  device process counters: {dev_counters}; gap between requests {a.gap_ms:g} ms; {load_text(lds)}",
          flush=True)
    return {**summary, "ratio_p50": r50, "ratio_p99": r99, "load": lds, "device_counters": dev_counters}


# ----- figure 3: frame age at the camera node ---------------------------------------------------
def fig_age(a, tmp: Path) -> dict:
    from swim_flow.transport import free_port

    print(f"\n== 3. camera frame age at the camera node: twin node (marked frames) -> MJPEG -> camera node -> sink, "
          f"{a.seconds:g} s", flush=True)
    port = free_port()
    twin_log, sink_log = tmp / "twin-age.json", tmp / "sink-age.json"
    flow = tmp / "age.yaml"
    flow.write_text(textwrap.dedent(f"""
        name: bench-twin-age
        recording: {{enabled: false}}
        stop: {{grace_s: 5.0}}
        nodes:
          - id: twin
            node: {HERE / 'bench_nodes' / 'marked_twin.py'}
            params: {{camera_port: {port}, out: "{twin_log}"}}
          - id: camera
            node: camera
            params: {{source: "http://127.0.0.1:{port}/stream.mjpg", open_timeout_s: 30, stall_timeout_s: 2.0}}
          - id: sink
            node: {HERE / 'bench_nodes' / 'frame_age_sink.py'}
            params: {{out: "{sink_log}"}}
            inputs:
              frame: {{source: camera/frame, queue_size: 4}}
              capture: {{source: camera/capture, queue_size: 4}}
        """))
    warm = 4.0  # twin start-up (imports, model, first frames) and the camera node's connection
    ld = Load(())
    proc = subprocess.Popen([sys.executable, "-m", "swim_flow.cli", "run", str(flow), "--quiet",
                             "--stop-after", str(a.seconds + warm)], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")})
    tree = TreeCpu(proc.pid)
    try:
        stdout, stderr = proc.communicate(timeout=a.seconds + 120)
    except subprocess.TimeoutExpired:
        proc.kill()
        stdout, stderr = proc.communicate()
    lds = ld.end(extra_own_s=tree.stop())
    if proc.returncode != 0 or not twin_log.exists() or not sink_log.exists():
        raise SystemExit(f"frame-age dataflow failed (exit {proc.returncode}):\n{stdout[-3000:]}\n{stderr[-3000:]}")
    tw, sk = json.loads(twin_log.read_text()), json.loads(sink_log.read_text())
    fps, lat_frames = float(tw["fps"]), int(tw["latency_frames"])
    t_state = {int(k): t for k, t in tw["renders"]}
    first_pub: dict[int, tuple[float, float, int]] = {}
    for seq, k, t0, t1 in tw["published"]:
        if k is not None and k not in first_pub:
            first_pub[k] = (t0, t1, seq)
    rows = sk["rows"]
    t_begin = rows[0][2] + 1.0 if rows else 0.0  # skip the first second of the stream
    rows = [row for row in rows if row[2] >= t_begin]
    unread = sum(1 for row in rows if row[1] is None or int(row[1]) not in first_pub)
    total, held, render, render_enc, transport, send, deliver = [], [], [], [], [], [], []
    for seq, k, cap_t, age, cam_seq, stamp, recv in rows:
        k = None if k is None else int(k)
        if k is None or k not in first_pub or k not in t_state or k + lat_frames not in t_state:
            continue
        t0, t1, _ = first_pub[k]
        ts, ts_out = t_state[k], t_state[k + lat_frames]  # frame k leaves the delay line in iteration k + L
        total.append(1000 * (cap_t - ts))
        held.append(1000 * (ts_out - ts))
        render.append(1000 * (t0 - ts_out))
        render_enc.append(1000 * (t1 - t0))
        transport.append(1000 * (cap_t - t1))
        send.append(1000 * age)
        deliver.append(1000 * (recv - stamp))
    published_in = [p for p in tw["published"] if p[3] >= t_begin and (not rows or p[3] <= rows[-1][2])]
    ids = [int(row[1]) for row in rows if row[1] is not None]
    skipped = (max(ids) - min(ids) + 1 - len(set(ids))) if ids else 0
    configured_ms = 1000 * lat_frames / fps
    print(f"  camera {fps:g} fps, latency_frames {lat_frames} (configured latency {configured_ms:.1f} ms); "
          f"{len(total)} frames matched, {unread} unreadable, {skipped} renders in the window never reached the "
          f"camera node (of {len(published_in)} published); {load_text(lds)} [this benchmark = the whole dataflow]")
    print(f"\n  {'stage':<58}{'p50 ms':>9}{'p99 ms':>9}")
    table = [
        ("latency_frames x frame interval (state k -> state k+L)", held),
        ("render of frame k+L (state k+L -> publish call of k)", render),
        ("JPEG encode (publish call -> on the stream)", render_enc),
        ("transport + decode (on the stream -> FrameGrabber capture)", transport),
        ("= age at the camera node (state -> capture)", total),
        ("camera node: capture -> frame sent (its 'age' field)", send),
        ("delivery: camera node send -> next node's loop", deliver),
    ]
    out = {"fps": fps, "latency_frames": lat_frames, "configured_latency_ms": configured_ms, "matched": len(total),
           "unreadable": unread, "skipped": skipped, "published": len(published_in), "load": lds,
           "twin_stats": tw.get("stats")}
    for label, v in table:
        print(f"  {label:<58}{pct(v, 50):>9.2f}{pct(v, 99):>9.2f}")
        out[label] = {"p50": pct(v, 50), "p99": pct(v, 99)}
    tp99 = pct(transport, 99)
    print(f"  configured camera latency {configured_ms:.1f} ms (not transport); transport+decode p99 {tp99:.1f} ms, "
          f"bar (ours) < one frame period {BAR_AGE_TRANSPORT_P99_MS:.1f} ms: {verdict(tp99 < BAR_AGE_TRANSPORT_P99_MS)}",
          flush=True)
    out.update({"age_p50": pct(total, 50), "age_p99": pct(total, 99), "transport_p50": pct(transport, 50),
                "transport_p99": tp99})
    return out


# ----- figure 4: calibration -----------------------------------------------------------------
EMPTY_PACKING = {"task": "packing", "instruction": "calibration: nothing on the table", "direction": "left",
                 "robot": {"reset_joints": []}, "objects": []}


def fig_calibration(a, tmp: Path) -> dict:
    import can

    from swim_hardware.calibration import Calibration
    from swim_twin.camera import extrinsics, intrinsics
    from swim_twin.config import load
    from swim_twin.experimenter import ExperimenterClient
    from swim_twin.rig import TwinRig

    table_poses, check_poses = ["0.2,0.17,0", "0.2,-0.17,0"], ["0.33,0.24,20", "0.02,-0.24,-15"]
    print(f"\n== 4. calibration on the twin: swim-flow calibrate --place-board-url, table poses {table_poses}, "
          f"check poses {check_poses}", flush=True)
    bus = can.Bus(interface="virtual", channel=f"bench-calib-{os.getpid()}")
    rig = TwinRig(load(), bus)
    out = tmp / "calib.yaml"
    try:
        rig.start(_scene())
        ExperimenterClient(rig.experimenter_url).layout(EMPTY_PACKING)
        time.sleep(0.5)
        cmd = [sys.executable, "-m", "swim_flow.cli", "calibrate", "--camera", rig.camera_url, "--out", str(out),
               "--place-board-url", rig.experimenter_url + "/board"]
        for p in table_poses:
            cmd += ["--table-pose", p]
        for p in check_poses:
            cmd += ["--check-pose", p]
        ru0 = resource.getrusage(resource.RUSAGE_CHILDREN)
        ld = Load()
        t0 = time.monotonic()
        r = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=300)
        secs = time.monotonic() - t0
        ru1 = resource.getrusage(resource.RUSAGE_CHILDREN)
        lds = ld.end(extra_own_s=(ru1.ru_utime + ru1.ru_stime) - (ru0.ru_utime + ru0.ru_stime))
        spec, stats = rig.cam_spec, rig.stats()
    finally:
        rig.close()
        bus.shutdown()
    if r.returncode != 0:
        print(f"  calibrate failed (exit {r.returncode}):\n{textwrap.indent(r.stdout + r.stderr, '    ')}")
        return {"ok": False, "stdout": r.stdout, "stderr": r.stderr, "load": lds}
    m_rms = re.search(r"RMS reprojection error: ([\d.]+) px over (\d+) views", r.stdout)
    m_pl = re.search(r"table-plane error at (\d+) known points \(([^)]*)\): mean ([\d.]+) mm, max ([\d.]+) mm", r.stdout)
    rms, views = float(m_rms[1]), int(m_rms[2])
    points, source, pmean, pmax = int(m_pl[1]), m_pl[2], float(m_pl[3]), float(m_pl[4])
    cal = Calibration.load(out)
    k_true, d_true = intrinsics(spec)
    _, tvec = extrinsics(spec)
    k = cal.camera_matrix
    pos_err_mm = 1000 * float(np.linalg.norm(np.asarray(cal.camera_position) - np.asarray(spec.position)))
    skipped = r.stdout.count("not detected, skipped")
    print(f"  {views} views ({skipped} poses skipped, board not detected), {secs:.1f} s; camera frames "
          f"{stats['camera']['frames']} (late {stats['camera']['late']}); {load_text(lds)}")
    print(f"\n  {'quantity':<44}{'value':>12}  target")
    print(f"  {'RMS reprojection error':<44}{rms:>9.3f} px  <= {TARGET_RMS_PX} px {verdict(rms <= TARGET_RMS_PX)}")
    print(f"  {'table-plane error, mean (' + source + ')':<44}{pmean:>9.3f} mm  <= {TARGET_PLANE_MM} mm "
          f"{verdict(pmean <= TARGET_PLANE_MM)}")
    print(f"  {'table-plane error, max':<44}{pmax:>9.3f} mm  (info, {points} points)")
    print(f"  {'focal length error vs the twin':<44}{k[0, 0] - k_true[0, 0]:>+9.2f} px  (info; true {k_true[0, 0]:.1f})")
    print(f"  {'principal point error vs the twin':<44}{k[0, 2] - k_true[0, 2]:>+9.2f} px, {k[1, 2] - k_true[1, 2]:+.2f} px"
          f"  (info)")
    print(f"  {'camera position error vs the twin':<44}{pos_err_mm:>9.2f} mm  (info)", flush=True)
    return {"ok": True, "rms_px": rms, "views": views, "plane_mean_mm": pmean, "plane_max_mm": pmax,
            "plane_points": points, "plane_source": source, "seconds": secs, "skipped_poses": skipped,
            "focal_err_px": float(k[0, 0] - k_true[0, 0]), "pp_err_px": [float(k[0, 2] - k_true[0, 2]),
                                                                           float(k[1, 2] - k_true[1, 2])],
            "camera_position_err_mm": pos_err_mm, "dist": [float(v) for v in cal.dist_coeffs],
            "dist_true": [float(v) for v in d_true], "load": lds}


# ----- summary ---------------------------------------------------------------------------------
def summary_rows(res: dict) -> list[tuple[str, str, str, str]]:
    rows = []
    if "headroom" in res:
        h = res["headroom"]
        for r in h["runs"]:
            if r.get("control"):
                rows.append((f"1 control, camera at {r['fps_target']:g} Hz: overruns / lost",
                             f"{r['overruns']} / {r['lost_s']:.3f} s ({100 * r['lost_fraction']:.1f} %)", "info", ""))
                continue
            rows.append((f"1 headroom at {r['fps_target']:g} Hz camera + 10 Hz commands"
                         + (" (margin)" if r.get("margin") else ""),
                         f"{r['headroom']:.2f}x (windows {r['headroom_min']:.2f}-{r['headroom_max']:.2f})",
                         f">= {TARGET_HEADROOM:g}x", verdict(r["headroom"] >= TARGET_HEADROOM)))
            rows.append((f"1 overruns / lost time at {r['fps_target']:g} Hz",
                         f"{r['overruns']} / {r['lost_s']:.3f} s ({100 * r['lost_fraction']:.1f} %)", "info", ""))
            rows.append((f"1 camera fps / late at {r['fps_target']:g} Hz", f"{r['fps']:.1f} / {r['late']}", "info", ""))
        rec = h["recommended_fps"]
        rows.append(("1 recommended camera rate (2 cores)", "none" if rec is None else f"{rec:g} Hz", "", ""))
    if "can" in res:
        c = res["can"]
        for impl in ("swim_zenoh", "virtual"):
            rows.append((f"2 CAN round trip p50 / p99, {impl}", f"{c[impl]['p50'][0]:.3f} / {c[impl]['p99'][0]:.3f} ms",
                         f"p99 < {BAR_CAN_P99_MS:g} ms (ours)" if impl == "swim_zenoh" else "reference",
                         verdict(c[impl]["p99"][0] < BAR_CAN_P99_MS) if impl == "swim_zenoh" else ""))
        rows.append(("2 ratio swim_zenoh / virtual, p50", f"{c['ratio_p50'][0]:.1f} ({c['ratio_p50'][1]:.1f}-"
                     f"{c['ratio_p50'][2]:.1f})", "info", ""))
    if "age" in res:
        g = res["age"]
        rows.append(("3 frame age at the camera node p50 / p99", f"{g['age_p50']:.1f} / {g['age_p99']:.1f} ms",
                     "info", ""))
        rows.append(("3   of which configured latency", f"{g['configured_latency_ms']:.1f} ms "
                     f"({g['latency_frames']} frame)", "info", ""))
        rows.append(("3   of which transport + decode p50 / p99", f"{g['transport_p50']:.1f} / {g['transport_p99']:.1f} ms",
                     f"p99 < {BAR_AGE_TRANSPORT_P99_MS:.1f} ms (ours)",
                     verdict(g["transport_p99"] < BAR_AGE_TRANSPORT_P99_MS)))
    if "calibration" in res:
        c = res["calibration"]
        if c.get("ok"):
            rows.append(("4 calibration RMS reprojection error", f"{c['rms_px']:.3f} px", f"<= {TARGET_RMS_PX} px",
                         verdict(c["rms_px"] <= TARGET_RMS_PX)))
            rows.append(("4 table-plane error mean / max", f"{c['plane_mean_mm']:.3f} / {c['plane_max_mm']:.3f} mm",
                         f"mean <= {TARGET_PLANE_MM} mm", verdict(c["plane_mean_mm"] <= TARGET_PLANE_MM)))
        else:
            rows.append(("4 calibration", "failed", "", "MISS"))
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=12.0, help="measurement time per headroom rate and for the age")
    ap.add_argument("--windows", type=int, default=3, help="headroom: the time is split into this many windows")
    ap.add_argument("--only", default=",".join(FIGURES), help=f"comma-separated subset of {', '.join(FIGURES)}")
    ap.add_argument("--rates", default="30,20,15,10", help="camera rates to try, highest first, until one reaches 2x")
    ap.add_argument("--no-margin", dest="margin", action="store_false",
                    help="headroom: do not also run the rate below the recommended one")
    ap.add_argument("--control-fps", type=float, default=1.0,
                    help="after the sweep, one run with the camera at this rate to see the overruns it leaves (0 = skip)")
    ap.add_argument("--trials", type=int, default=6, help="interleaved CAN trials (ABBA)")
    ap.add_argument("--count", type=int, default=200, help="round trips per CAN trial")
    ap.add_argument("--gap-ms", type=float, default=5.0, help="pause between CAN round trips")
    ap.add_argument("--json", metavar="PATH", help="also write every figure's numbers here")
    a = ap.parse_args()
    only = [s.strip() for s in a.only.split(",") if s.strip()]
    bad = [s for s in only if s not in FIGURES]
    if bad:
        ap.error(f"--only: unknown figure(s) {bad} (choose from {', '.join(FIGURES)})")
    os.environ.setdefault("MUJOCO_GL", "egl")
    la = os.getloadavg()
    t_start = time.monotonic()
    print(f"twin benchmark: python {sys.version.split()[0]}, {os.cpu_count()} cpus, load avg {la[0]:.1f} / "
          f"{la[1]:.1f} / {la[2]:.1f} (1/5/15 min), MUJOCO_GL={os.environ['MUJOCO_GL']}", flush=True)
    res: dict = {"machine": {"cpus": os.cpu_count(), "loadavg": la, "python": sys.version.split()[0]}}
    funcs = {"headroom": fig_headroom, "can": fig_can, "age": fig_age, "calibration": fig_calibration}
    with tempfile.TemporaryDirectory() as d:
        for name in FIGURES:
            if name in only:
                res[name] = funcs[name](a, Path(d))
    rows = summary_rows(res)
    w = max(len(r[0]) for r in rows) + 2
    la1 = os.getloadavg()
    print(f"\n== summary ({time.monotonic() - t_start:.0f} s; load avg {la[0]:.1f} at start, {la1[0]:.1f} at end, "
          f"{os.cpu_count()} cores shared)")
    print(f"  {'figure':<{w}}{'value':<34}{'target':<26}result")
    for name, value, target, ok in rows:
        print(f"  {name:<{w}}{value:<34}{target:<26}{ok}")
    if a.json:
        Path(a.json).write_text(json.dumps(res, indent=1, default=str))
        print(f"wrote {a.json}")


if __name__ == "__main__":
    main()
