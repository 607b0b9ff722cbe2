"""Which training task does the frozen MiniLM put each held-out phrasing next to?

Run by hand:

    .venv/bin/python benchmarks/phrasings.py [--object "green hexagonal prism"] [--csv out.csv]

The policy can only tell reaching from grasping (both name an object) by the verb phrase, and it
learned that from six training templates per task. A held-out wording is read the way its MiniLM
states resemble the training wordings'. This prints, per held-out template, the mean-pooled MiniLM
cosine similarity (the sentence embedding MiniLM was trained for) to the nearest training
template of each task, twice: with the object named (as the policy sees it) and with the object
replaced by "object" (the verb phrase alone). A held-out template whose nearest task is not its
own is one the policy has no reason to read correctly.
"""

from __future__ import annotations

import argparse
import csv

import torch


def embed(text_side, text: str) -> torch.Tensor:
    """Mean-pooled, unit-norm MiniLM states of ``text`` (the model's own frozen text path)."""
    h = text_side.features(text)
    v = h.mean(0)
    return v / v.norm()


def nearest_by_task(text_side, text: str, train: list[tuple[str, torch.Tensor]]) -> dict[str, float]:
    e = embed(text_side, text)
    best: dict[str, float] = {}
    for task, v in train:
        best[task] = max(best.get(task, -1.0), float(e @ v))
    return best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--object", default="green hexagonal prism", help="object named in the templates")
    ap.add_argument("--direction", default="left")
    ap.add_argument("--csv", default="", help="also write the rows to this CSV file")
    args = ap.parse_args()
    torch.set_num_threads(1)

    from spirob.instructions import HELDOUT_TEMPLATES, TRAIN_TEMPLATES
    from swim_vla.modeling_swim_vla import TextSide

    side = TextSide("minilm_frozen", max_tokens=48)
    rows = []
    for obj in (args.object, "object"):
        fill = lambda t: t.format(direction=args.direction, object=obj)  # noqa: E731
        train = [(task.value, embed(side, fill(t))) for task, ts in TRAIN_TEMPLATES.items() for t in ts]
        for task, ts in HELDOUT_TEMPLATES.items():
            for t in ts:
                sims = nearest_by_task(side, fill(t), train)
                nearest = max(sims, key=sims.get)
                rows.append({"object": obj, "task": task.value, "heldout": fill(t), "nearest": nearest,
                             **{f"sim_{k}": round(v, 3) for k, v in sorted(sims.items())}})
    print(f"{'named':<8}{'task':<10}{'held-out phrasing':<58}{'nearest':<10}grasping reaching packing")
    for r in rows:
        flag = "" if r["nearest"] == r["task"] else "  <- read as " + r["nearest"]
        named = "object" if r["object"] == "object" else "named"
        print(f"{named:<8}{r['task']:<10}{r['heldout'][:56]:<58}{r['nearest']:<10}"
              f"{r['sim_grasping']:>8.2f}{r['sim_reaching']:>9.2f}{r['sim_packing']:>8.2f}{flag}")
    wrong = [r for r in rows if r["nearest"] != r["task"] and r["object"] != "object"]
    print(f"\n{len(wrong)} of {len(rows) // 2} held-out templates (object named) sit nearest another task's "
          "training templates")
    if args.csv:
        with open(args.csv, "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=list(rows[0]))
            w.writeheader()
            w.writerows(rows)


if __name__ == "__main__":
    main()
