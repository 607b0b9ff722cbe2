#!/usr/bin/env python
"""The measured comparison section of docs/deploy.md, from `scripts/run_comparison.sh` outputs.

    .venv/bin/python scripts/comparison_report.py [--trials runs/trials] [--update docs/deploy.md]

Prints (or writes between the ``<!-- trials -->`` markers of --update) the success table of every
trials directory under --trials (runs of one cell add up), the runs that failed, SWIM's
virtual-to-twin transfer and, per emulated latency, SWIM planning time and direct query latency.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))


def _captured(fn, args) -> str:
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        fn(args)
    return buf.getvalue().rstrip()


def report(trials_root: Path) -> str:
    import deploy as figures

    from swim_twin.trials import load_results, table_of

    dirs = sorted(str(p.parent) for p in trials_root.glob("*/results.jsonl"))
    if not dirs:
        raise SystemExit(f"{trials_root}: no trials directories (run scripts/run_comparison.sh first)")
    n = {}
    for d in dirs:
        cell = re.sub(r"-from\d+$", "", Path(d).name)
        n[cell] = n.get(cell, 0) + len(load_results(d))
    sizes = sorted(set(n.values()))
    out = [f"Trials: `scripts/run_comparison.sh` (one trial at a time; the twin lays out held-out conditions "
           f"0-{max(sizes) - 1} of each task with hand-placement error; the same policy checkpoint in both deployments); "
           f"{'/'.join(map(str, sizes))} trials per cell.", "", table_of(dirs).rstrip(), ""]
    failed = []
    for d in dirs:
        bad = [r for r in load_results(d) if r.exit_code != 0 or r.error]
        if bad:
            failed.append(f"{Path(d).name}: {len(bad)} run(s) failed ({bad[0].error or 'exit code %d' % bad[0].exit_code})")
    if failed:
        out += ["Runs that failed (counted as failures): " + "; ".join(failed), ""]
    ns = argparse.Namespace(trials=[d for d in dirs if Path(d).name.startswith("swim-")])
    out += ["SWIM's plan against its execution (the virtual world's verdict on U, then the referee's on the twin "
            "playing the same U open-loop):", "", _captured(figures.figure_transfer, ns), ""]
    latencies = sorted({int(m.group(1)) for d in dirs if (m := re.search(r"-(\d+)ms", Path(d).name))})
    for lat in latencies:
        ns = argparse.Namespace(trials=[d for d in dirs if re.search(rf"-{lat}ms(-from\d+)?$", Path(d).name)])
        text = _captured(figures.figure_planning, ns) + "\n" + _captured(figures.figure_latency, ns)
        out += [f"emulated extra latency {lat} ms:", "", "```", text, "```", ""]
    return "\n".join(out).rstrip() + "\n"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--trials", default=str(ROOT / "runs" / "trials"), help="directory of trials directories")
    ap.add_argument("--update", metavar="DOC", help="replace the <!-- trials --> section of this markdown file")
    args = ap.parse_args()
    text = report(Path(args.trials))
    if args.update:
        doc = Path(args.update)
        src = doc.read_text()
        a, b = "<!-- trials -->\n", "<!-- /trials -->"
        if a not in src or b not in src:
            raise SystemExit(f"{doc}: no {a.strip()} ... {b} section")
        doc.write_text(src[: src.index(a) + len(a)] + text + src[src.index(b):])
        print(f"updated {doc}")
    else:
        print(text, end="")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
