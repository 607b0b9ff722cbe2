"""Success rates of a policy on held-out conditions, by SWIM virtual rollout in simulation.

One rollout per condition (as in the paper's Table III); with ``tries`` > 1, SWIM's re-planning
(``plan_sequence``): here the planning world is the judging world, so that figure is pass@N, the
most re-planning can give (on the twin the referee judges on its own: ``swim-flow trials``). Writes ``results.jsonl`` (one line per
condition, with its command sequence U), ``summary.md`` (the success-rate table) and ``outcomes.png`` (target / initial-tip
positions coloured by outcome, the paper's Fig. 4 layout) to ``out_dir``.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from spirob.scene import DEFAULT_WORKSPACE, SHAPE_NAMES, SceneSpec, Task
from spirob.sampling import sample_conditions

from .virtual_rollout import EXECUTE_STEPS, MAX_STEPS, plan_sequence


def wilson(successes: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion (95 % by default)."""
    if n <= 0:
        return (float("nan"), float("nan"))
    p = successes / n
    d = 1 + z * z / n
    c = (p + z * z / (2 * n)) / d
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return (max(0.0, c - h), min(1.0, c + h))


@dataclass
class TaskScore:
    task: str
    successes: int
    trials: int

    @property
    def rate(self) -> float:
        return self.successes / self.trials if self.trials else float("nan")


def evaluate_policy(
    policy_dir: str | Path,
    out_dir: str | Path,
    tasks: list[str] | None = None,
    split: str = "test",
    conditions: int | None = None,
    execute_steps: int = EXECUTE_STEPS,
    max_steps: int = MAX_STEPS,
    seed: int = 0,
    progress: bool = True,
    phrasing: str = "train",
    tries: int = 1,
    stop_on_success: bool = True,
    ensemble: float | None = None,
    judge_every: int | None = None,
) -> dict[str, TaskScore]:
    """Roll the policy out on ``conditions`` (default: all) conditions per task; return scores.

    ``phrasing="heldout"`` words the instructions with templates never seen in training, which
    measures generalisation to unseen wording on the same scenes. ``tries``: virtual rollouts
    per condition until one succeeds (module docstring). ``stop_on_success=False`` runs every
    rollout to ``max_steps`` and judges where it ends: whether the policy keeps a success it
    reached, which is what a deployment that goes on querying (direct) ends in. ``ensemble`` and
    ``judge_every``: temporal ensembling of the chunks and how often completion is judged
    (``virtual_rollout``).
    """
    if tries < 1:
        raise ValueError(f"tries must be >= 1, got {tries}")
    from spirob.env import SpiRobEnv
    from swim_vla.policy import Policy

    policy = Policy.load(policy_dir)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    env = SpiRobEnv(render=True)
    scores: dict[str, TaskScore] = {}
    rows: list[dict] = []
    task_names = tasks or [t.value for t in Task]
    specs = {t: sample_conditions(Task(t), split, n=conditions, seed=seed, phrasing=phrasing)
             for t in task_names}
    bar = tqdm(total=sum(len(v) for v in specs.values()), desc="eval", disable=not progress, unit="cond")
    with open(out / "results.jsonl", "w") as fh:
        for task, task_specs in specs.items():
            ok = 0
            for done, spec in enumerate(task_specs, start=1):
                t0 = time.perf_counter()
                plan = plan_sequence(policy, spec, env, execute_steps, max_steps, tries=tries,
                                     stop_on_success=stop_on_success, seed=seed, ensemble=ensemble,
                                     judge_every=judge_every)
                res = plan.result
                ok += res.success
                row = {
                    "condition_id": spec.condition_id, "task": task, "instruction": spec.instruction,
                    "target_shape": SHAPE_NAMES[spec.target.shape] if spec.target is not None else None,
                    "success": res.success, "reason": res.result.reason, "metrics": res.result.metrics,
                    "steps": int(len(res.commands)), "steps_to_success": res.steps_to_success,
                    "queries": res.queries,
                    "policy_ms_per_query": 1000 * res.policy_seconds / max(res.queries, 1),
                    "tries": [bool(t.success) for t in plan.tries], "queries_all_tries": plan.queries,
                    "seconds": time.perf_counter() - t0, "marker_xy": _marker(spec, env),
                    "commands": res.commands.tolist(),  # U (float32 values, exact), ready to replay
                }
                rows.append(row)
                fh.write(json.dumps(row) + "\n")
                fh.flush()
                bar.set_postfix_str(f"{task} {ok}/{done}")
                bar.update(1)
            scores[task] = TaskScore(task, ok, len(task_specs))
    bar.close()
    env.close()
    (out / "summary.md").write_text(summary_table(scores, policy_dir, f"{split} ({phrasing} phrasings)", tries,
                                                  rows if not stop_on_success else None, max_steps)
                                    + "\n" + execution_line(execute_steps, ensemble, judge_every) + "\n\n"
                                    + template_table(rows) + "\n" + shape_table(rows))
    plot_outcomes(rows, out / "outcomes.png")
    return scores


def _marker(spec: SceneSpec, env) -> list[float]:
    """Where the paper's outcome plot puts a trial: the target, or for packing the reset tip."""
    if spec.target is not None:
        return [spec.target.x, spec.target.y]
    env.reset(spec)
    return [float(v) for v in env.body_state().tip]


def summary_table(scores: dict[str, TaskScore], policy_dir: str | Path, split: str, tries: int = 1,
                  went_on: list[dict] | None = None, max_steps: int = MAX_STEPS) -> str:
    """The success-rate table; ``went_on``: the rows of rollouts that did not stop at a success,
    whose table then also says how many reached one at a chunk end and how many of those kept it."""
    how = ("virtual rollout, 1 per condition" if tries == 1 else
           f"up to {tries} virtual rollouts per condition, the first success counts: pass@{tries}, the "
           "planning world being the judging world here")
    head, rule = "| task | successes | trials | success rate |", "|---|---|---|---|"
    if went_on is not None:
        how += f", never stopped: every rollout runs {max_steps} commands and is judged where it ends"
        head = ("| task | successes at the end | trials | success rate | complete at a chunk end "
                "| of those, kept to the end |")
        rule += "---|---|"
    lines = [f"# Success rates of `{policy_dir}` on {split} conditions ({how})", "", head, rule]
    for s in scores.values():
        line = f"| {s.task} | {s.successes} | {s.trials} | {100 * s.rate:.0f}% |"
        if went_on is not None:
            reached = [r for r in went_on if r["task"] == s.task and r.get("steps_to_success") is not None]
            line += f" {len(reached)} | {sum(r['success'] for r in reached)} of {len(reached)} |"
        lines.append(line)
    return "\n".join(lines) + "\n"


def execution_line(execute_steps: int, ensemble: float | None, judge_every: int | None) -> str:
    """How the rollouts executed the chunks, so that summaries of different settings are not confused."""
    line = f"Executed per query: K = {execute_steps} commands"
    line += (f"; temporal ensemble of the chunks, decay m = {ensemble:g}" if ensemble is not None
             else "; the newest chunk only")
    line += ("; completion judged at each query's end" if judge_every is None
             else f"; completion judged every {judge_every} steps")
    return line + "."


def _grouped(rows: list[dict], label) -> list[tuple[str, str, list[dict]]]:
    """``rows`` grouped by (task, ``label(row)``), in task order and then by label; a ``label`` of
    None leaves the row out. The per-template and per-shape tables share it."""
    groups: dict[tuple[str, str], list[dict]] = {}
    for r in rows:
        name = label(r)
        if name is not None:
            groups.setdefault((r["task"], name), []).append(r)
    order = [t.value for t in Task]
    return [(task, name, sel) for (task, name), sel in
            sorted(groups.items(), key=lambda kv: (order.index(kv[0][0]), kv[0][1]))]


def template_table(rows: list[dict]) -> str:
    """Success per instruction template: a wording the policy misreads shows up as one bad row."""
    from spirob.instructions import template_of

    def label(r: dict) -> str:
        found = template_of(r["instruction"], r["task"])
        return f"{found[0].value} {found[1]}: `{found[2]}`" if found else "free text"

    lines = ["## Per instruction template", "", "| task | template | successes | trials | success rate |",
             "|---|---|---|---|---|"]
    for task, name, sel in _grouped(rows, label):
        ok = sum(bool(r["success"]) for r in sel)
        lines.append(f"| {task} | {name} | {ok} | {len(sel)} | {100 * ok / len(sel):.0f}% |")
    return "\n".join(lines) + "\n"


#: Grasping failures by the wrap they reached (degrees round the target; success needs > 290):
#: none started, stalled on the way, or a near miss.
WRAP_KINDS = (("no wrap", 0.0, 1.0), ("stalled 1-200 deg", 1.0, 200.0), ("past 200 deg", 200.0, math.inf))


def shape_table(rows: list[dict]) -> str:
    """Success per target shape and, for grasping, the failures by the wrap they reached.

    Why: boxes and stars are where the expert's own bound is lowest (docs/tasks.md), and a lever
    that turns wraps that never start into near misses moves no success rate; both show here.
    """
    groups = _grouped(rows, lambda r: r.get("target_shape"))
    if not groups:
        return ""
    kinds = [k[0] for k in WRAP_KINDS]
    lines = ["## Per target shape", "",
             "| task | target shape | successes | trials | success rate | " + " | ".join(f"failed: {k}" for k in kinds) + " |",
             "|---|---|---|---|---|" + "---|" * len(kinds)]
    for task, shape, sel in groups:
        ok = sum(bool(r["success"]) for r in sel)
        failed = [r for r in sel if not r["success"]]
        if task == Task.GRASPING.value:
            wraps = [float(r["metrics"].get("wrap_deg", 0.0)) for r in failed]
            cells = [str(sum(lo <= w < hi for w in wraps)) for _, lo, hi in WRAP_KINDS]
        else:
            cells = ["-"] * len(kinds)
        lines.append(f"| {task} | {shape} | {ok} | {len(sel)} | {100 * ok / len(sel):.0f}% | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def plot_outcomes(rows: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tasks = sorted({r["task"] for r in rows}, key=[t.value for t in Task].index)
    fig, axes = plt.subplots(1, len(tasks), figsize=(4.2 * len(tasks), 4.2), squeeze=False)
    for ax, task in zip(axes[0], tasks):
        sel = [r for r in rows if r["task"] == task]
        xy = np.array([r["marker_xy"] for r in sel])
        good = np.array([r["success"] for r in sel])
        # camera orientation: forward (x) up, left (+y) to the left
        ax.scatter(-xy[good, 1], xy[good, 0], c="tab:green", s=28, label="success")
        ax.scatter(-xy[~good, 1], xy[~good, 0], c="tab:red", s=28, marker="x", label="failure")
        ax.plot([0, 0], [0, 0.425], color="0.6", lw=3, zorder=0)
        ax.set_title(f"{task}: {good.sum()}/{len(sel)}")
        ws = DEFAULT_WORKSPACE  # same frame in every panel, so panels compare
        ax.set_xlim(-ws.y_max, -ws.y_min)
        ax.set_ylim(ws.x_min, ws.x_max)
        ax.set_aspect("equal")
        ax.set_xlabel("-y [m] (image right)")
        ax.set_ylabel("x [m] (image up)")
    axes[0][0].legend(loc="lower left", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
