"""``swim-flow demos report DIR``: contact sheet, summary table, and the expert's test success.

The contact sheet has one row per task: first frame, final frame, the backbone over time (table
frame) and the commands of all trajectories of that condition overlaid, so distinctness is
visible. The expert's success rate on *test* conditions (one planned sequence each, rolled out
and checked again here) is the upper bound the policy is compared against.
"""

from __future__ import annotations

import json
import time
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import numpy as np

from swim_demos import format as fmt


def expert_test_success(task: str, n: int | None, seed: int = 0, workers: int = 2,
                        expert: str = "default", draw: int = 0) -> dict[str, Any]:
    """Plan one sequence per test condition, roll it out without rendering, check success
    (``expert``: the variant the dataset was generated with; ``draw``: the sampler's seed, the one
    ``swim-flow eval --seed`` draws its test conditions with)."""
    from spirob.sampling import sample_conditions
    from swim_demos.experts.base import ExpertUnavailable, get_expert

    try:
        get_expert(task, expert)
    except ExpertUnavailable as exc:
        return {"task": task, "expert": expert, "available": False, "reason": str(exc)}
    specs = sample_conditions(task, "test", n=n, seed=draw)
    jobs = [(task, s.to_dict(), seed, expert) for s in specs]
    t0 = time.perf_counter()
    if workers > 1 and len(jobs) > 1:
        with ProcessPoolExecutor(max_workers=workers, mp_context=get_context("spawn")) as pool:
            results = list(pool.map(_test_one, jobs))
    else:
        results = [_test_one(j) for j in jobs]
    ok = sum(r["success"] for r in results)
    per_target: dict[str, list[int]] = {}  # target shape -> [successes, conditions]
    for spec, r in zip(specs, results):
        if spec.target is not None:
            cell = per_target.setdefault(spec.target.shape.value, [0, 0])
            cell[0] += int(r["success"])
            cell[1] += 1
    return {"task": task, "expert": expert, "available": True, "draw": draw, "n": len(results), "successes": ok,
            "success_rate": ok / len(results) if results else None,
            "seconds": time.perf_counter() - t0, "per_target_shape": per_target,
            "failed_ids": [r["condition_id"] for r in results if not r["success"]],
            "failures": [r for r in results if not r["success"]][:10]}


def _test_one(job: tuple[str, dict[str, Any], int, str]) -> dict[str, Any]:
    from spirob.scene import SceneSpec
    from swim_demos import sim
    from swim_demos.experts.base import ExpertPlanError, get_expert
    from swim_demos.generate import condition_seed

    task, spec_d, seed, variant = job
    spec = SceneSpec.from_dict(spec_d)
    expert = get_expert(task, variant)
    try:
        (cmds,) = expert.plan(spec, np.random.default_rng(condition_seed(seed, spec.condition_id)), n=1)
    except ExpertPlanError as exc:
        return {"condition_id": spec.condition_id, "success": False, "reason": str(exc)}
    res = sim.rollout(spec, np.asarray(cmds))  # independent re-check of the expert's claim
    return {"condition_id": spec.condition_id, "success": bool(res.success), "reason": res.reason}


def _example_conditions(episodes: list[dict[str, Any]]) -> list[list[int]]:
    """For each task, the episode numbers of its first condition."""
    first: dict[str, str] = {}
    groups: dict[str, list[int]] = {}
    for i, e in enumerate(episodes):
        first.setdefault(e["task"], e["condition_id"])
        if e["condition_id"] == first[e["task"]]:
            groups.setdefault(e["task"], []).append(i)
    return [groups[t] for t in groups]


def contact_sheet(ds: Any, path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    groups = _example_conditions(ds.episodes)
    fig, axes = plt.subplots(len(groups), 4, figsize=(16, 4 * len(groups)), squeeze=False)
    colours = plt.cm.viridis
    for row, eps in zip(axes, groups):
        e0 = ds.episodes[eps[0]]
        ep_dir = ds.root / e0["path"]
        first = fmt.decode_png(ep_dir / fmt.FRAMES / fmt.frame_name(0))
        final = fmt.decode_png(ep_dir / fmt.FRAMES / fmt.FINAL_FRAME)
        arr = ds.episode_arrays(eps[0])
        for ax, img, title in ((row[0], first, "first frame"), (row[1], final, "final frame")):
            ax.imshow(img)
            if title == "first frame":
                a = arr["anchors"][0] * np.array(img.shape[1::-1])
                ax.plot(a[:, 0], a[:, 1], "o", ms=5, mfc="none", mec="yellow")
            ax.set_title(f"{e0['task']} {e0['condition_id']}: {title}\n\"{e0['instruction']}\"", fontsize=9)
            ax.axis("off")
        bb = arr["backbone"]
        steps = np.linspace(0, len(bb) - 1, min(len(bb), 12)).astype(int)
        for j, t in enumerate(steps):
            row[2].plot(-bb[t, :, 1], bb[t, :, 0], color=colours(j / max(1, len(steps) - 1)), lw=1.2)
        fb = np.load(ep_dir / "final_backbone.npy")
        row[2].plot(-fb[:, 1], fb[:, 0], "r-", lw=2, label="final")
        row[2].set_aspect("equal")
        row[2].set_title("backbone over time, dark to light (as the camera sees it)", fontsize=9)
        row[2].set_xlabel("-y (m)")
        row[2].set_ylabel("x (m)")
        row[2].legend(fontsize=7)
        for k, i in enumerate(eps):
            c = ds.episode_arrays(i)["commands"]
            tt = np.arange(len(c)) * 0.1
            col = plt.cm.tab10(k)
            row[3].plot(tt, c[:, 0], "-", color=col, label=f"ep{k} left")
            row[3].plot(tt, c[:, 1], "--", color=col, label=f"ep{k} right")
        dmin = ds.episodes[eps[0]].get("expert", {}).get("min_pairwise_distance")
        row[3].set_title(f"{len(eps)} command sequences (solid left, dashed right)\n"
                         f"min pairwise distance {dmin:.4f} N m" if dmin is not None else "commands", fontsize=9)
        row[3].set_xlabel("s")
        row[3].set_ylabel("torque (N m)")
        row[3].legend(fontsize=6, ncol=2)
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return path


def summary_table(ds: Any, manifest: dict[str, Any], tests: list[dict[str, Any]]) -> str:
    """Markdown table: per task conditions, trajectories, lengths, distinctness, acceptance, test rate."""
    from swim_demos.generate import tally
    from swim_demos.writer import completed_conditions

    from swim_demos.corrections import correction_policies, summarize as corrections_summary

    everything = completed_conditions(ds.root)
    done = {cid: m for cid, m in everything.items() if "source_condition" not in m}  # the expert's slots
    by_task = tally(done)
    dmins: dict[str, list[float]] = {}
    for meta in done.values():
        if meta["status"] == "ok":
            dmins.setdefault(meta["task"], []).append(meta["min_pairwise_distance"])
    lens: dict[str, list[int]] = {}
    for e in ds.episodes:
        if "source_condition" not in e:
            lens.setdefault(e["task"], []).append(e["length"])
    test_by = {r["task"]: r for r in tests}
    lines = ["| task | train cond. | failed | redrawn (draws tried) | traj. | steps (mean) "
             "| min pairwise dist. (N m, worst) | expert acceptance | expert test success |",
             "|---|---|---|---|---|---|---|---|---|"]
    for task in sorted(by_task):
        t = by_task[task]
        r = test_by.get(task)
        test = (f"{r['successes']}/{r['n']} ({100 * r['success_rate']:.0f}%)" if r and r.get("available")
                and r["n"] else "not measured")
        acc = f"{100 * t['acceptance_rate']:.0f}% of {t['rollouts']}" if t["rollouts"] else "-"
        L = lens.get(task, [0])
        dmin = min(dmins[task]) if dmins.get(task) else float("nan")
        lines.append(f"| {task} | {t['conditions']} | {t['failed']} | {t['redrawn']} ({t['draws']}) | "
                     f"{len(L)} | {np.mean(L):.1f} | {dmin:.4f} | {acc} | {test} |")
    rounds = correction_policies(everything)
    if rounds:  # a `swim-flow demos correct` dataset: what each round added to the expert's episodes
        lines += ["", "| policy (SHA-1) | task | corrected conditions | policy rollouts ok | branches planned "
                  "| corrective traj. | of them the policy's own | their steps |", "|---|---|---|---|---|---|---|---|"]
        for sha in rounds:
            for task, c in sorted(corrections_summary(everything, [], 0.0, sha)["per_task"].items()):
                lines.append(f"| {sha} | {task} | {c['conditions']} | {c['policy_successes']}/{c['policy_rollouts']} | "
                             f"{c['planned']} | {c['recorded']} | {c['kept']} | {c['steps']} |")
    size = sum(p.stat().st_size for p in ds.root.rglob("*") if p.is_file())
    lines.append("")
    lines.append(f"{len(ds.episodes)} episodes, {len(ds)} samples, {size / 2**20:.1f} MiB, "
                 f"fingerprint {ds.fingerprint}, status {manifest.get('status')}")
    if manifest.get("runs"):
        wall = sum(r["wall_seconds"] for r in manifest["runs"])
        lines.append(f"generation wall time (all runs): {wall / 60:.1f} min")
    return "\n".join(lines)


def make_report(root: str | Path, out: str | Path | None = None, test_conditions: int | None = 10,
                seed: int = 0, workers: int = 2) -> dict[str, Any]:
    """Write ``contact_sheet.png`` and ``summary.md`` under ``out`` and print the table."""
    from swim_demos.dataset import DemoDataset

    root = Path(root)
    ds = DemoDataset(root)
    manifest = fmt.check_manifest(root)
    out = Path(out) if out else root / "report"
    out.mkdir(parents=True, exist_ok=True)
    sheet = contact_sheet(ds, out / "contact_sheet.png")
    tests: list[dict[str, Any]] = []
    if test_conditions != 0:
        experts = fmt.dataset_experts(manifest)
        for task in sorted({e["task"] for e in ds.episodes}):
            r = expert_test_success(task, test_conditions, seed=seed, workers=workers,
                                    expert=experts.get(task, "default"))
            tests.append(r)
            if r.get("available"):
                print(f"expert test success {task} ({r['expert']} expert): {r['successes']}/{r['n']} "
                      f"({100 * r['success_rate']:.0f}%) in {r['seconds']:.1f} s")
    table = summary_table(ds, manifest, tests)
    (out / "summary.md").write_text("# Demonstration dataset report\n\n" + table + "\n\n"
                                    "![contact sheet](contact_sheet.png)\n")
    (out / "expert_test.json").write_text(json.dumps(tests, indent=1))
    print(table)
    print(f"wrote {sheet} and {out / 'summary.md'}")
    return {"contact_sheet": str(sheet), "tests": tests, "table": table}


def training_coverage(results: list[dict[str, Any]], episodes: list[dict[str, Any]]) -> dict[str, dict[str, list[int]]]:
    """A policy's training-split evaluation (``swim-flow eval --split train``: each slot's first draw)
    split by whether the dataset demonstrates that draw or the expert's search failed on it and the
    slot was redrawn: ``{target: {"demonstrated": [grasped, n], "redrawn": [grasped, n]}}`` (target
    ``"-"`` for tasks with none). Why: it tells a policy that misses what it was shown from one that
    misses what no demonstration covers (docs/policy.md, "Where the boxes are lost")."""
    demonstrated = {e["condition_id"] for e in episodes}
    out: dict[str, dict[str, list[int]]] = {}
    for i, r in enumerate(results):
        cid = r.get("condition_id")
        if not isinstance(cid, str) or "-train-" not in cid or "success" not in r:
            raise ValueError(f"result {i + 1}: needs a training condition_id and success (from `swim-flow eval "
                             f"--split train`), got condition_id={cid!r}")
        _tally(out, r.get("target_shape") or "-", ("demonstrated", "redrawn"),
               "demonstrated" if cid in demonstrated else "redrawn", r["success"])
    return out


def _tally(out: dict[str, dict[str, list[int]]], target: str, cells: tuple[str, str], cell: str,
           success: Any) -> None:
    """Count one result into ``out[target][cell]`` = [successes, results] (both cells start at 0)."""
    c = out.setdefault(target, {k: [0, 0] for k in cells})[cell]
    c[0] += bool(success)
    c[1] += 1


def expert_coverage(results: list[dict[str, Any]], specs: list[Any], missed: set[str]
                    ) -> dict[str, dict[str, list[int]]]:
    """A policy's test evaluation split by whether its expert grasps the same condition
    (``expert_test_success``'s ``failed_ids``): ``{target: {"expert grasps": [policy grasps, n],
    "expert misses": [...]}}``. ``specs`` are the conditions the bound was measured on; a result
    whose target is not where that condition's is comes from another draw and is refused. Why: every
    policy measured grasps (almost) none of the conditions its expert misses (docs/policy.md, "The
    expert's reach bounds the policy's grasps"), so the expert's misses bound the policy."""
    by_id = {s.condition_id: s for s in specs}
    out: dict[str, dict[str, list[int]]] = {}
    for i, r in enumerate(results):
        cid = r.get("condition_id")
        spec = by_id.get(cid)
        if spec is None:
            raise ValueError(f"result {i + 1}: condition_id {cid!r} is not one of the {len(specs)} test conditions "
                             f"the bound was measured on")
        if not isinstance(r.get("success"), bool):
            raise ValueError(f"result {i + 1} ({cid}): needs success true/false, got {r.get('success')!r}")
        t = spec.target
        xy = r.get("marker_xy")
        if t is not None:
            if not (isinstance(xy, (list, tuple)) and len(xy) == 2 and all(isinstance(v, (int, float)) for v in xy)):
                raise ValueError(f"result {i + 1} ({cid}): needs marker_xy [x, y] (the target's position, written "
                                 f"by `swim-flow eval`) to check its draw, got {xy!r}")
            if abs(xy[0] - t.x) > 1e-4 or abs(xy[1] - t.y) > 1e-4:
                raise ValueError(f"result {i + 1} ({cid}): its target is at {xy}, the bound's condition has it at "
                                 f"[{t.x}, {t.y}]: the evaluation used another --seed than the bound's --draw")
        _tally(out, t.shape.value if t is not None else "-", ("expert grasps", "expert misses"),
               "expert misses" if cid in missed else "expert grasps", r["success"])
    return out
