"""Demonstration pipeline benchmark (run by hand): generation time split, per-frame write cost,
disk size per frame, loader speed, and frame-encoding alternatives measured on real frames.

    .venv/bin/python benchmarks/demos.py --out /tmp/demos_bench [--task packing] [--conditions N]
"""

from __future__ import annotations

import argparse
import shutil
import time
from pathlib import Path

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default="/tmp/demos_bench")
    ap.add_argument("--task", action="append", default=None)
    ap.add_argument("--conditions", type=int, default=None)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--keep", action="store_true", help="keep an existing --out (resume)")
    args = ap.parse_args()

    import cv2

    from swim_demos import format as fmt
    from swim_demos.dataset import DemoDataset
    from swim_demos.generate import GenerateConfig, format_summary, generate

    out = Path(args.out)
    if out.exists() and not args.keep:
        shutil.rmtree(out)
    t0 = time.perf_counter()
    run = generate(GenerateConfig(out=str(out), tasks=tuple(args.task or ["packing"]),
                                  conditions=args.conditions, workers=args.workers))
    print(f"generation: {time.perf_counter() - t0:.1f} s wall")
    print(format_summary(run, out))

    ds = DemoDataset(out)
    rng = np.random.default_rng(0)
    idx = rng.integers(0, len(ds), 400)
    t = time.perf_counter()
    for i in idx:
        ds[int(i)]
    per = (time.perf_counter() - t) / len(idx)
    frame_bytes = sum(e["frame_bytes"] for e in ds.episodes) / sum(e["length"] + 1 for e in ds.episodes)
    print(f"loader: {1e3 * per:.2f} ms per random sample ({len(ds)} samples), "
          f"{frame_bytes / 1024:.1f} KiB per PNG frame on disk")

    frames = [ds[int(i)]["image"] for i in idx[:50]]
    raw = np.stack(frames)
    np.save(out / "_raw.npy", raw)
    mm = np.load(out / "_raw.npy", mmap_mode="r")
    t = time.perf_counter()
    for k in range(len(mm)):
        np.array(mm[k])
    raw_ms = 1e3 * (time.perf_counter() - t) / len(mm)
    (out / "_raw.npy").unlink()
    print(f"raw mmap .npy: {raw[0].nbytes / 1024:.0f} KiB/frame, {raw_ms:.3f} ms read")
    for name, ext, params in (("png1", ".png", [cv2.IMWRITE_PNG_COMPRESSION, 1]),
                              ("png3", ".png", [cv2.IMWRITE_PNG_COMPRESSION, 3]),
                              ("png6", ".png", [cv2.IMWRITE_PNG_COMPRESSION, 6]),
                              ("jpeg95", ".jpg", [cv2.IMWRITE_JPEG_QUALITY, 95])):
        t = time.perf_counter()
        bufs = [cv2.imencode(ext, f[:, :, ::-1], params)[1] for f in frames]
        enc = 1e3 * (time.perf_counter() - t) / len(frames)
        t = time.perf_counter()
        dec = [cv2.imdecode(b, cv2.IMREAD_COLOR) for b in bufs]
        dec_ms = 1e3 * (time.perf_counter() - t) / len(frames)
        err = max(int(np.abs(d[:, :, ::-1].astype(int) - f).max()) for d, f in zip(dec, frames))
        size = np.mean([len(b) for b in bufs]) / 1024
        print(f"{name:7s}: {size:6.1f} KiB/frame, encode {enc:.2f} ms, decode {dec_ms:.2f} ms, max abs err {err}")
    _ = fmt


if __name__ == "__main__":
    main()
