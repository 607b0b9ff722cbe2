"""``swim-flow trials``: n physical trials of one deployment on the twin, in the paper's table form."""

from __future__ import annotations

import argparse

from swim_deploy.cli import _positive


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "trials", help="run n trials of a deployment dataflow on the physical twin (held-out conditions)",
        description="Keeps one twin up, and for each held-out condition lays it out and resets the robot "
                    "through the experimenter channel, runs the dataflow (configured for the trial, otherwise "
                    "unchanged), and records the referee's verdict. Writes per-trial recordings, results.jsonl, "
                    "summary.md (Wilson 95 %% intervals, the paper's physical table beside) and outcomes.png. "
                    "With --table DIR... it prints the combined table of earlier runs instead.")
    p.add_argument("--dataflow", help="deployment dataflow (dataflows/swim.yaml or dataflows/direct.yaml)")
    p.add_argument("--task", choices=["packing", "reaching", "grasping"])
    p.add_argument("--n", type=_positive, default=20, help="number of trials (default 20)")
    p.add_argument("--start", type=int, default=0, help="first held-out condition index (default 0)")
    p.add_argument("--out", help="output directory (default runs/trials/<dataflow>-<task>[-<latency>ms])")
    p.add_argument("--extra-latency-ms", type=float, default=None,
                   help="emulated extra policy latency per query (the paper's 7B model: ~700); default: the dataflow's")
    p.add_argument("--seed", type=int, default=0, help="hand-placement seed of the first trial")
    p.add_argument("--timeout", type=float, default=180.0, help="seconds allowed per trial")
    p.add_argument("--fps", type=float, default=20.0,
                   help="twin camera rate (default 20: what 2 cores sustain with 2x headroom; the camera model does 30)")
    p.add_argument("--set", action="append", default=[], metavar="NODE.PARAM=VALUE",
                   help="extra parameter override for every trial's dataflow (e.g. policy.checkpoint=DIR)")
    p.add_argument("--table", nargs="+", metavar="DIR", help="print the combined table of these trials directories")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from .trials import TrialsConfig, TrialsError, run_trials, table_of

    if args.table:
        print(table_of(args.table), end="")
        return 0
    if not args.dataflow or not args.task:
        raise TrialsError("trials: give --dataflow FILE and --task T (or --table DIR...)")
    if args.extra_latency_ms is not None and args.extra_latency_ms < 0:
        raise TrialsError(f"--extra-latency-ms must be >= 0, got {args.extra_latency_ms}")
    out = args.out or str(Path("runs/trials") / (Path(args.dataflow).stem + f"-{args.task}" + (
        f"-{args.extra_latency_ms:.0f}ms" if args.extra_latency_ms is not None else "")))
    cfg = TrialsConfig(args.dataflow, args.task, args.n, out, args.extra_latency_ms, start=args.start,
                       seed=args.seed, timeout_s=args.timeout, fps=args.fps, extra_sets=args.set)
    results = run_trials(cfg, progress=not args.no_progress)
    print((Path(out) / "summary.md").read_text(), end="")
    ok = sum(r.success for r in results)
    print(f"{ok}/{len(results)} successes; recordings, results.jsonl, summary.md and outcomes.png in {out}")
    return 0
