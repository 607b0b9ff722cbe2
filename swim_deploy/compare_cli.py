"""``swim-flow compare A.rrd B.rrd``: two deployment runs side by side (one .rrd, a plot, a text table)."""

from __future__ import annotations

import argparse


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "compare", help="compare two deployment recordings (SWIM vs direct): one side-by-side .rrd, a plot, a table",
        description="Reads two deployment recordings (e.g. trial-XX.rrd of `swim-flow trials`) and writes "
                    "DIR/compare.rrd (both runs under /<name>/..., on a trial_time timeline that starts each run "
                    "at 0, with a side-by-side blueprint; open it with `swim-flow view`), DIR/compare.png (true "
                    "body shape over time, torques sent, outcomes) and prints outcome, steps, planning and "
                    "execution time of both. A run with a virtual_world node is SWIM, else direct.")
    p.add_argument("a", metavar="A.rrd")
    p.add_argument("b", metavar="B.rrd")
    p.add_argument("--out", default="runs/compare", metavar="DIR", help="output directory (default runs/compare)")
    p.add_argument("--names", metavar="A,B",
                   help="prefixes of the two runs in compare.rrd (default: their deployments, e.g. direct,swim; "
                        "swim_1,swim_2 for two of a kind)")
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    from .compare import compare, parse_names

    names = parse_names(args.names)  # refused before any file is read
    res = compare(args.a, args.b, args.out, names)
    print(res.text, end="")
    size = res.rrd.stat().st_size / 2**20
    print(f"wrote {res.rrd} ({size:.1f} MiB; open with `swim-flow view {res.rrd}`) and {res.png} "
          f"in {res.seconds:.1f} s")
    return 0
