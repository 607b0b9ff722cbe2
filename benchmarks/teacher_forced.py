"""A policy at the expert's own states: how far its commands are from the demonstration's.

Closed-loop success mixes two errors: the chunk the policy gives at a state the expert visited,
and the states its own commands lead to. This measures the first alone, on the training
demonstrations (no simulation): at every ``--every``-th step of the first ``--episodes``
demonstrations of ``--task``, the first command and the mean of the first 8 (what the rollout
executes) against the demonstration's, for the active drive (the one the demonstration pulls
hardest), with "hold the last command" as the reference a policy that knew what it sent could
at least match. Binned by the demonstration's command, it shows whether the policy pulls too
little where the expert pulls hard. Run by hand:

    .venv/bin/python benchmarks/teacher_forced.py --policy checkpoints/swim_vla [--data data/demos]
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

EXECUTED = 8  #: commands executed per query (the paper's K)
BINS = (0.0, 0.03, 0.06, 0.10, 0.16)  #: N m, of the demonstration's active-drive command


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--policy", default="checkpoints/swim_vla")
    ap.add_argument("--data", default="data/demos")
    ap.add_argument("--task", default="grasping", choices=["packing", "reaching", "grasping"])
    ap.add_argument("--episodes", type=int, default=40, help="first N demonstrations of the task")
    ap.add_argument("--every", type=int, default=3, help="query every N-th step")
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)

    from swim_demos.dataset import DemoDataset
    from swim_vla.policy import Policy

    ds = DemoDataset(args.data)
    policy = Policy.load(args.policy)
    eps = [i for i, e in enumerate(ds.episodes) if e["task"] == args.task][: args.episodes]
    first_index = np.flatnonzero(ds.sample_steps() == 0)  # sample index of each episode's step 0
    rows = []  # (expert first, policy first, last command, expert 8-mean, policy 8-mean)
    for ep in eps:
        cmds = ds.episode_arrays(ep)["commands"]
        active = int(np.argmax(cmds.sum(0)))
        for t in range(0, len(cmds), args.every):
            it = ds[int(first_index[ep]) + t]
            out = policy.predict(it["image"], it["instruction"], it["tendons"], seed=t,
                                 previous_tendon_lengths=it["prev_tendons"], step=it["step"],
                                 previous_command=it["prev_command"]).commands
            n = min(EXECUTED, len(cmds) - t)
            rows.append((cmds[t, active], out[0, active], it["prev_command"][active],
                         cmds[t:t + n, active].mean(), out[:n, active].mean()))
    r = np.array(rows, dtype=float) * 1000  # mN m
    print(f"{args.policy} on {len(eps)} {args.task} demonstrations of {args.data}, {len(r)} states "
          f"(a query every {args.every} steps), active drive, mN m")
    print(f"first command: mean |policy - expert| {np.abs(r[:, 1] - r[:, 0]).mean():.1f}, "
          f"bias {np.mean(r[:, 1] - r[:, 0]):+.1f}; holding the last command: {np.abs(r[:, 2] - r[:, 0]).mean():.1f}")
    print(f"first {EXECUTED} commands' mean: mean |policy - expert| {np.abs(r[:, 4] - r[:, 3]).mean():.1f}")
    print("| expert's command (mN m) | states | expert first | policy first | expert 8-mean | policy 8-mean |")
    print("|---|---|---|---|---|---|")
    for lo, hi in zip(BINS[:-1], BINS[1:]):
        m = (r[:, 0] >= lo * 1000) & (r[:, 0] < hi * 1000)
        if m.any():
            print(f"| {lo * 1000:.0f}-{hi * 1000:.0f} | {m.sum()} | {r[m, 0].mean():.1f} | {r[m, 1].mean():.1f} "
                  f"| {r[m, 3].mean():.1f} | {r[m, 4].mean():.1f} |")


if __name__ == "__main__":
    main()
