"""Transport benchmark: swim-flow node -> node vs bare Zenoh between two processes.

The bare-Zenoh subscriber takes the frame out of the sample as a numpy array inside its
callback (the least any consumer does); the runtime additionally hands the sample to the node's
main thread through a queue and decodes the msgpack header.

256x256x3 uint8 frames (196 KB), at 10 Hz and as fast as possible. On a small shared machine one
trial's p50 moves by +-30 %, so raw and runtime trials are *interleaved* (ABBA order) and the
figures are medians over trials, with the min-max spread across trials; the ratio is the median
of the per-trial paired ratios. Targets: 10 Hz p50 ratio <= 1.2 and runtime p50 < 1 ms.

    .venv/bin/python benchmarks/transport.py [--trials 6] [--count 60] [--max-trials 3] [--max-count 500]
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


def runtime_run(count: int, rate: float, size: int, tmp: Path) -> dict:
    out = tmp / f"rt-{rate}.json"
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
    r = subprocess.run([sys.executable, "-m", "swim_flow.cli", "run", str(flow), "--quiet"], cwd=ROOT,
                       capture_output=True, text=True, timeout=300)
    if r.returncode != 0:
        raise SystemExit(f"runtime benchmark run failed:\n{r.stderr}")
    return json.loads(out.read_text())


def stats(res: dict, size: int) -> dict:
    lat = np.asarray(res["lat_ms"][5:])  # skip warm-up
    n = len(res["lat_ms"])
    dur = res["duration_s"] or float("nan")
    extra = {}
    if "lat_transport_ms" in res:
        extra["p50_transport"] = float(np.percentile(res["lat_transport_ms"][5:], 50))
    return {**extra, "n": n, "p50": float(np.percentile(lat, 50)), "p99": float(np.percentile(lat, 99)),
            "fps": (n - 1) / dur, "mb_s": (n - 1) * size * size * 3 / dur / 1e6}


def interleaved(label: str, rate: float, count: int, trials: int, size: int, tmp: Path) -> dict:
    """Run ``trials`` raw/runtime pairs in ABBA order; per-trial stats for both."""
    out: dict[str, list[dict]] = {"raw": [], "runtime": []}
    for t in range(trials):
        order = ("raw", "runtime") if t % 2 == 0 else ("runtime", "raw")
        for impl in order:
            run = raw_run if impl == "raw" else runtime_run
            out[impl].append(stats(run(count, rate, size, tmp), size))
        r, q = out["raw"][-1], out["runtime"][-1]
        print(f"  {label} trial {t + 1}/{trials}: raw p50 {r['p50']:.3f} ms, runtime p50 {q['p50']:.3f} ms, "
              f"ratio {q['p50'] / r['p50']:.2f}; fps raw {r['fps']:.0f} runtime {q['fps']:.0f}", flush=True)
    return out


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
    a = ap.parse_args()
    sys.path.insert(0, str(ROOT))
    print(f"frames {a.size}x{a.size}x3 uint8 = {a.size * a.size * 3 / 1000:.0f} KB, python {sys.version.split()[0]}, "
          f"{os.cpu_count()} cpus, load avg {os.getloadavg()[0]:.1f}")
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        cases = [("10 Hz", interleaved("10 Hz", 10.0, a.count, a.trials, a.size, tmp))]
        if a.max_trials:
            cases.append(("max rate", interleaved("max rate", 0.0, a.max_count, a.max_trials, a.size, tmp)))
    print(f"\n{'case':<10}{'impl':<9}{'p50 ms (min-max)':>22}{'p99 ms (min-max)':>22}{'frames/s (min-max)':>24}")
    summary = {}
    for label, res in cases:
        for impl in ("raw", "runtime"):
            rows = res[impl]
            p50, p99, fps = _med(rows, "p50"), _med(rows, "p99"), _med(rows, "fps")
            print(f"{label:<10}{impl:<9}{p50[0]:>8.3f} ({p50[1]:.3f}-{p50[2]:.3f}){p99[0]:>8.3f} ({p99[1]:.3f}-{p99[2]:.3f})"
                  f"{fps[0]:>9.0f} ({fps[1]:.0f}-{fps[2]:.0f})")
        ratios = np.array([q["p50"] / r["p50"] for r, q in zip(res["raw"], res["runtime"])])
        tput = np.array([q["fps"] / r["fps"] for r, q in zip(res["raw"], res["runtime"])])
        pt = [q["p50_transport"] for q in res["runtime"] if "p50_transport" in q]
        if pt:
            print(f"{'':<10}runtime p50 at the transport callback (before the node loop): {np.median(pt):.3f} ms")
        print(f"{'':<10}ratio runtime/raw (median of paired trials): p50 {np.median(ratios):.2f} "
              f"(spread {ratios.min():.2f}-{ratios.max():.2f}), throughput {np.median(tput):.2f} "
              f"(spread {tput.min():.2f}-{tput.max():.2f})")
        summary[label] = {"ratio_p50": float(np.median(ratios)), "runtime_p50": _med(res["runtime"], "p50")[0], **res}
    if a.json:
        Path(a.json).write_text(json.dumps(summary, indent=1))
    r10, p10 = summary["10 Hz"]["ratio_p50"], summary["10 Hz"]["runtime_p50"]
    print(f"targets: p50 ratio <= 1.2 at 10 Hz: {'OK' if r10 <= 1.2 else 'MISSED'} ({r10:.2f}); "
          f"runtime p50 < 1 ms at 10 Hz: {'OK' if p10 < 1 else 'MISSED'} ({p10:.3f} ms)")


if __name__ == "__main__":
    main()
