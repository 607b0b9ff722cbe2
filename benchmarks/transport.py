"""Transport benchmark: swim-flow node -> node vs bare Zenoh between two processes.

The bare-Zenoh subscriber takes the frame out of the sample as a numpy array inside its
callback (the least any consumer does); the runtime additionally hands the sample to the node's
main thread through a queue and decodes the msgpack header.

256x256x3 uint8 frames (196 KB), at 10 Hz and as fast as possible. On a small shared machine one
trial's p50 moves by +-30 %, so raw and runtime trials are *interleaved* (ABBA order) and the
figures are medians over trials, with the min-max spread across trials; the ratio is the median
of the per-trial paired ratios. Targets: 10 Hz p50 ratio <= 1.2 and runtime p50 < 1 ms.

``--split`` adds a third implementation, ``split``: the same two nodes under two launchers that
share one run over an endpoint (``--nodes pub --listen EP`` / ``--nodes sub --connect EP``, as on
two hosts; here on loopback), interleaved with the other two.

``--detect N`` instead measures how long a launcher takes to report the other host gone, N times
each: after SIGKILL of the other launcher, and after its link goes silent (all its processes
SIGSTOPped), with the default lease.

    .venv/bin/python benchmarks/transport.py [--trials 6] [--count 60] [--max-trials 3] [--max-count 500] [--split]
    .venv/bin/python benchmarks/transport.py --detect 5
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
HERE = Path(__file__).resolve().parent

RAW = r'''
import json, sys, time, threading, numpy as np, zenoh
sys.path.insert(0, sys.argv[4])
from swim_flow.transport import make_config
role, ep, n, _, rate, size, out = sys.argv[1], sys.argv[2], int(sys.argv[3]), sys.argv[4], float(sys.argv[5]), int(sys.argv[6]), sys.argv[7]
if role == "sub":
    s = zenoh.open(make_config("peer", [ep], []))
    lat, done, times = [], threading.Event(), []
    def cb(sample):
        # a minimal real consumer: get the frame as a numpy array, then take the time
        frame = np.frombuffer(sample.payload.to_bytes(), np.uint8).reshape(size, size, 3)
        now = time.time_ns()
        lat.append((now - int.from_bytes(sample.attachment.to_bytes()[:8], "little")) / 1e6)
        times.append(time.monotonic())
        if len(lat) >= n: done.set()
    sub = s.declare_subscriber("bench/raw", cb)
    tok = s.liveliness().declare_token("bench/ready")
    done.wait(120)
    json.dump({"lat_ms": lat, "duration_s": times[-1] - times[0] if times else 0}, open(out, "w"))
    s.close()
else:
    s = zenoh.open(make_config("peer", ["tcp/127.0.0.1:0"], [ep]))
    pub = s.declare_publisher("bench/raw", congestion_control=zenoh.CongestionControl.BLOCK)
    while not list(s.liveliness().get("bench/ready", timeout=1.0)):
        time.sleep(0.05)
    while not pub.matching_status.matching:
        time.sleep(0.01)
    time.sleep(0.3)
    frame = np.random.default_rng(0).integers(0, 255, (size, size, 3), dtype=np.uint8)
    period = 1.0 / rate if rate else 0.0
    nxt = time.monotonic()
    for i in range(n):
        pub.put(frame.tobytes(), attachment=time.time_ns().to_bytes(8, "little"))
        if period:
            nxt += period
            time.sleep(max(0.0, nxt - time.monotonic()))
    time.sleep(1.0)
    s.close()
'''


def raw_run(count: int, rate: float, size: int, tmp: Path) -> dict:
    from swim_flow.transport import free_port

    ep = f"tcp/127.0.0.1:{free_port()}"
    out = tmp / f"raw-{rate}.json"
    script = tmp / "raw.py"
    script.write_text(RAW)
    args = [str(count), str(ROOT), str(rate), str(size), str(out)]
    sub = subprocess.Popen([sys.executable, str(script), "sub", ep, *args])
    time.sleep(0.5)
    pub = subprocess.Popen([sys.executable, str(script), "pub", ep, *args])
    pub.wait(180)
    sub.wait(180)
    return json.loads(out.read_text())


def _bench_flow(count: int, rate: float, size: int, tmp: Path, out: Path) -> Path:
    flow = tmp / "bench.yaml"
    flow.write_text(textwrap.dedent(f"""
        name: bench
        recording: {{enabled: false}}
        nodes:
          - id: pub
            node: {HERE / 'bench_nodes' / 'bench_pub.py'}
            params: {{rate_hz: {rate}, count: {count}, size: {size}}}
          - id: sub
            node: {HERE / 'bench_nodes' / 'bench_sub.py'}
            params: {{count: {count}, out: "{out}"}}
            inputs: {{frame: {{source: pub/frame, queue_size: 1000}}}}
            finishes_run: true
        """))
    return flow


def runtime_run(count: int, rate: float, size: int, tmp: Path) -> dict:
    out = tmp / f"rt-{rate}.json"
    flow = _bench_flow(count, rate, size, tmp, out)
    r = subprocess.run([sys.executable, "-m", "swim_flow.cli", "run", str(flow), "--quiet"], cwd=ROOT,
                       capture_output=True, text=True, timeout=300)
    if r.returncode != 0:
        raise SystemExit(f"runtime benchmark run failed:\n{r.stderr}")
    return json.loads(out.read_text())


def split_run(count: int, rate: float, size: int, tmp: Path) -> dict:
    """Publisher and subscriber under two launchers sharing one run (two hosts, on loopback)."""
    from swim_flow.transport import free_port

    out = tmp / f"split-{rate}.json"
    flow = _bench_flow(count, rate, size, tmp, out)
    ep, run_id = f"tcp/127.0.0.1:{free_port()}", f"bench-split-{os.getpid()}-{time.monotonic_ns()}"
    cmd = [sys.executable, "-m", "swim_flow.cli", "run", str(flow), "--quiet", "--run-id", run_id]
    a = subprocess.Popen([*cmd, "--nodes", "pub", "--listen", ep], cwd=ROOT, stdout=subprocess.PIPE,
                         stderr=subprocess.STDOUT, text=True)
    b = subprocess.run([*cmd, "--nodes", "sub", "--connect", ep], cwd=ROOT, capture_output=True, text=True,
                       timeout=300)
    a_out, _ = a.communicate(timeout=60)
    if b.returncode != 0 or a.returncode != 0:
        raise SystemExit(f"split benchmark run failed:\nA:\n{a_out}\nB:\n{b.stderr}")
    return json.loads(out.read_text())


IMPLS = {"raw": raw_run, "runtime": runtime_run, "split": split_run}


def stats(res: dict, size: int) -> dict:
    lat = np.asarray(res["lat_ms"][5:])  # skip warm-up
    n = len(res["lat_ms"])
    dur = res["duration_s"] or float("nan")
    extra = {}
    if "lat_transport_ms" in res:
        extra["p50_transport"] = float(np.percentile(res["lat_transport_ms"][5:], 50))
    return {**extra, "n": n, "p50": float(np.percentile(lat, 50)), "p99": float(np.percentile(lat, 99)),
            "fps": (n - 1) / dur, "mb_s": (n - 1) * size * size * 3 / dur / 1e6}


def interleaved(label: str, rate: float, count: int, trials: int, size: int, tmp: Path,
                impls: tuple[str, ...] = ("raw", "runtime")) -> dict:
    """Run ``trials`` rounds of ``impls`` in ABBA order (forward, then reversed); per-trial stats."""
    out: dict[str, list[dict]] = {i: [] for i in impls}
    for t in range(trials):
        for impl in impls if t % 2 == 0 else impls[::-1]:
            out[impl].append(stats(IMPLS[impl](count, rate, size, tmp), size))
        r = out["raw"][-1]
        parts = [f"{i} p50 {out[i][-1]['p50']:.3f} ms" for i in impls]
        ratios = [f"{i}/raw {out[i][-1]['p50'] / r['p50']:.2f}" for i in impls if i != "raw"]
        fps = [f"{i} {out[i][-1]['fps']:.0f}" for i in impls]
        print(f"  {label} trial {t + 1}/{trials}: {', '.join(parts)}; {', '.join(ratios)}; fps {' '.join(fps)}",
              flush=True)
    return out


DETECT_FLOW = """
name: detect
stop: {grace_s: 1.0}
recording: {enabled: false}
nodes:
  - id: src_a
    node: frame_source
    params: {width: 8, height: 8, square: 2}
    inputs: {tick: timer/hz/20}
  - id: echo_b
    node: echo
    inputs: {in: src_a/frame}
  - id: sink_a
    node: count_sink
    inputs: {in: echo_b/out}
"""


def _pids_with(marker: str) -> list[int]:
    """Pids whose environment holds ``marker`` (an env entry, NUL-terminated)."""
    pids = []
    for d in filter(str.isdigit, os.listdir("/proc")):
        try:
            if marker.encode() in open(f"/proc/{d}/environ", "rb").read():
                pids.append(int(d))
        except OSError:
            pass
    return pids


def detect_once(how: str, tmp: Path) -> float:
    """Seconds from SIGKILL (``kill``) / SIGSTOP of all processes (``silent``) of host B to host A's report."""
    import signal

    from swim_flow.transport import free_port

    flow = tmp / "detect.yaml"
    flow.write_text(DETECT_FLOW)
    ep, run_id = f"tcp/127.0.0.1:{free_port()}", f"detect-{os.getpid()}-{time.monotonic_ns()}"
    cmd = [sys.executable, "-u", "-m", "swim_flow.cli", "run", str(flow), "--run-id", run_id]
    a = subprocess.Popen([*cmd, "--nodes", "src_a,sink_a", "--listen", ep], cwd=ROOT, stdout=subprocess.PIPE,
                         stderr=subprocess.STDOUT, text=True)
    marker = f"SWIM_DETECT_HOST={run_id}\0"
    b = subprocess.Popen([*cmd, "--nodes", "echo_b", "--connect", ep], cwd=ROOT, stdout=subprocess.DEVNULL,
                         stderr=subprocess.DEVNULL, env={**os.environ, "SWIM_DETECT_HOST": run_id})
    try:
        for line in a.stdout:
            if "started" in line:
                break
        time.sleep(1.0)
        t0 = time.monotonic()
        if how == "kill":
            b.kill()
        else:
            for pid in _pids_with(marker):
                os.kill(pid, signal.SIGSTOP)
        for line in a.stdout:
            if "ERROR: lost host" in line:
                return time.monotonic() - t0
        raise SystemExit(f"host A never reported host B ({how})")
    finally:
        for pid in _pids_with(marker):
            os.kill(pid, signal.SIGKILL)
        b.wait(30)
        a.wait(30)


def detect_main(n: int) -> None:
    from swim_flow.transport import DEFAULT_LEASE_MS

    print(f"time for host A to report host B gone (lease {DEFAULT_LEASE_MS / 1000:g} s), {n} runs each")
    with tempfile.TemporaryDirectory() as d:
        for how in ("kill", "silent"):
            t = np.array([detect_once(how, Path(d)) for _ in range(n)])
            label = "SIGKILL of B's launcher" if how == "kill" else "B silent (SIGSTOP: a dropped link)"
            print(f"  {label:<36} median {np.median(t):.3f} s, min {t.min():.3f}, max {t.max():.3f}", flush=True)


def _med(rows: list[dict], key: str) -> tuple[float, float, float]:
    v = np.array([r[key] for r in rows])
    return float(np.median(v)), float(v.min()), float(v.max())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--trials", type=int, default=6, help="interleaved raw/runtime pairs at 10 Hz")
    ap.add_argument("--count", type=int, default=60, help="frames per 10 Hz trial")
    ap.add_argument("--max-trials", type=int, default=3, help="interleaved pairs at max rate")
    ap.add_argument("--max-count", type=int, default=500, help="frames per max-rate trial")
    ap.add_argument("--size", type=int, default=256)
    ap.add_argument("--json", metavar="PATH", help="also write all per-trial figures here")
    ap.add_argument("--split", action="store_true", help="also run the nodes under two launchers (two hosts)")
    ap.add_argument("--detect", type=int, metavar="N", default=0,
                    help="instead: time to report a SIGKILLed / silent other host, N times each")
    a = ap.parse_args()
    sys.path.insert(0, str(ROOT))
    print(f"frames {a.size}x{a.size}x3 uint8 = {a.size * a.size * 3 / 1000:.0f} KB, python {sys.version.split()[0]}, "
          f"{os.cpu_count()} cpus, load avg {os.getloadavg()[0]:.1f}")
    if a.detect:
        return detect_main(a.detect)
    impls = ("raw", "runtime", "split") if a.split else ("raw", "runtime")
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        cases = [("10 Hz", interleaved("10 Hz", 10.0, a.count, a.trials, a.size, tmp, impls))]
        if a.max_trials:
            cases.append(("max rate", interleaved("max rate", 0.0, a.max_count, a.max_trials, a.size, tmp, impls)))
    print(f"\n{'case':<10}{'impl':<9}{'p50 ms (min-max)':>22}{'p99 ms (min-max)':>22}{'frames/s (min-max)':>24}")
    summary = {}
    for label, res in cases:
        for impl in impls:
            rows = res[impl]
            p50, p99, fps = _med(rows, "p50"), _med(rows, "p99"), _med(rows, "fps")
            print(f"{label:<10}{impl:<9}{p50[0]:>8.3f} ({p50[1]:.3f}-{p50[2]:.3f}){p99[0]:>8.3f} ({p99[1]:.3f}-{p99[2]:.3f})"
                  f"{fps[0]:>9.0f} ({fps[1]:.0f}-{fps[2]:.0f})")
        summary[label] = dict(res)
        for impl in impls[1:]:
            ratios = np.array([q["p50"] / r["p50"] for r, q in zip(res["raw"], res[impl])])
            tput = np.array([q["fps"] / r["fps"] for r, q in zip(res["raw"], res[impl])])
            pt = [q["p50_transport"] for q in res[impl] if "p50_transport" in q]
            if pt:
                print(f"{'':<10}{impl} p50 at the transport callback (before the node loop): {np.median(pt):.3f} ms")
            print(f"{'':<10}ratio {impl}/raw (median of paired trials): p50 {np.median(ratios):.2f} "
                  f"(spread {ratios.min():.2f}-{ratios.max():.2f}), throughput {np.median(tput):.2f} "
                  f"(spread {tput.min():.2f}-{tput.max():.2f})")
            key = "" if impl == "runtime" else f"{impl}_"
            summary[label].update({f"{key}ratio_p50": float(np.median(ratios)),
                                   f"{key}runtime_p50": _med(res[impl], "p50")[0]})
    if a.json:
        Path(a.json).write_text(json.dumps(summary, indent=1))
    r10, p10 = summary["10 Hz"]["ratio_p50"], summary["10 Hz"]["runtime_p50"]
    print(f"targets: p50 ratio <= 1.2 at 10 Hz: {'OK' if r10 <= 1.2 else 'MISSED'} ({r10:.2f}); "
          f"runtime p50 < 1 ms at 10 Hz: {'OK' if p10 < 1 else 'MISSED'} ({p10:.3f} ms)")


if __name__ == "__main__":
    main()
