"""A policy's training-split success by demonstration coverage (run by hand): per target shape, the
first draws the dataset demonstrates against those the expert could not grasp (the slot redrawn).

    .venv/bin/swim-flow eval --policy checkpoints/swim_vla --split train --task grasping --out runs/train_eval
    .venv/bin/python scripts/train_coverage.py --eval runs/train_eval/results.jsonl --data data/demos_canonical
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def main(argv: list[str] | None = None) -> int:
    from swim_demos import format as fmt
    from swim_demos.report import training_coverage

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--eval", type=Path, required=True, help="results.jsonl of `swim-flow eval --split train`")
    ap.add_argument("--data", type=Path, required=True, help="the dataset the policy was trained on")
    args = ap.parse_args(argv)
    for path in (args.eval, args.data / fmt.EPISODES):
        if not path.is_file():
            ap.error(f"{path}: no such file")
    try:
        table = training_coverage([r for _, r in fmt.iter_jsonl(args.eval)],
                                  [e for _, e in fmt.iter_jsonl(args.data / fmt.EPISODES)])
    except fmt.DatasetFormatError as exc:  # a line that is not JSON: names the file and line
        ap.error(str(exc))
    except ValueError as exc:
        ap.error(f"{args.eval}: {exc}")
    print("| target | draw demonstrated: succeeded | draw never demonstrated (slot redrawn): succeeded |")
    print("|---|---|---|")
    for shape, cell in sorted(table.items()):
        d, r = cell["demonstrated"], cell["redrawn"]
        print(f"| {shape} | {d[0]}/{d[1]} | {f'{r[0]}/{r[1]}' if r[1] else '-'} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
