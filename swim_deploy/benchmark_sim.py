"""The paper's simulation table: four methods, one dataset, one budget, one evaluation.

For each method (``configs/policy/<method>.yaml``) ``run_benchmark`` trains it on the same dataset
for the same number of steps with the same seed (or takes a given checkpoint), then evaluates it
by SWIM virtual rollout on all held-out test conditions, with the training phrasings and with the
held-out phrasings. Everything is resumable: training resumes from its last checkpoint, and a
finished evaluation (its ``summary.md`` exists) is read back instead of rerun, so a long benchmark
can be continued in a later session.

Writes ``table.md`` (successes with Wilson 95 % intervals beside the paper's Table III, training
time, steps, samples/s, query p50), ``table.json`` and ``success.png``; each method's outcome plots
are in ``<method>/eval_<phrasing>/outcomes.png``.
"""

from __future__ import annotations

import csv
import json
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Optional

import numpy as np

from swim_flow.errors import UserError

from .evaluate import evaluate_policy, wilson

METHODS = ("swim_vla", "swim_vla_no_vsp", "swim_vla_no_diffusion", "openvla_oft")
TASKS = ("packing", "reaching", "grasping")
#: the paper's Table III (simulation, held-out conditions), success in %
PAPER_SIM = {"SWIM-VLA": (100, 96, 88), "SWIM-VLA w/o VSP": (98, 90, 78),
             "SWIM-VLA w/o diffusion": (94, 84, 69), "OpenVLA-OFT": (90, 72, 52)}


class BenchmarkError(UserError, ValueError):
    """A benchmark request that cannot run (unknown method, missing config or checkpoint)."""


@dataclass
class BenchmarkConfig:
    data: str
    out: str
    steps: int = 20000
    methods: tuple[str, ...] = METHODS
    configs_dir: str = "configs/policy"
    take: dict[str, str] = field(default_factory=dict)  # method -> an existing checkpoint to evaluate instead
    phrasings: tuple[str, ...] = ("train", "heldout")
    tasks: tuple[str, ...] = TASKS
    conditions: Optional[int] = None  # first N test conditions per task (default: all)
    seed: int = 0
    progress: bool = True


@dataclass
class MethodResult:
    key: str  # config stem, e.g. swim_vla_no_vsp
    method: str  # the paper's name, e.g. "SWIM-VLA w/o VSP"
    checkpoint: str
    scores: dict[str, dict[str, list[int]]]  # phrasing -> task -> [successes, trials]
    steps: Optional[int] = None
    train_minutes: Optional[float] = None
    samples_per_s: Optional[float] = None
    query_ms_p50: Optional[float] = None


def run_benchmark(cfg: BenchmarkConfig) -> list[MethodResult]:
    """Train (or take) and evaluate every method; write the table; return the per-method results."""
    from swim_vla.checkpoint import read_checkpoint
    from swim_vla.configuration_swim_vla import SwimVLAConfig, method_config

    unknown = sorted(set(cfg.take) - set(cfg.methods))
    if unknown:
        raise BenchmarkError(f"--take {unknown[0]}: not one of the benchmarked methods {list(cfg.methods)}")
    _check_same_data(cfg)
    out = Path(cfg.out)
    results = []
    for key in cfg.methods:
        mdir = out / key
        conf_path = Path(cfg.configs_dir) / f"{key}.yaml"
        if key in cfg.take:
            ckpt = Path(cfg.take[key])
            conf, meta, _ = read_checkpoint(ckpt, ("deployable", "diagnostics"))
            if conf.method != method_config(key).method:
                raise BenchmarkError(f"--take {key}={ckpt}: that checkpoint is {conf.method!r}, "
                                     f"not {method_config(key).method!r}")
            _check_taken(key, ckpt, conf, conf_path, cfg.steps)
            train_dir = ckpt.parent
        else:
            if not conf_path.is_file():
                raise BenchmarkError(f"method {key!r}: no config {conf_path}")
            conf = SwimVLAConfig.from_yaml(conf_path)
            train_dir = mdir / "train"
            ckpt = train_dir / "policy"
            done = _steps_of(ckpt) if (ckpt / "meta.json").is_file() else None
            if done is not None and done > cfg.steps:
                raise BenchmarkError(f"{ckpt} was trained for {done} steps, more than --steps {cfg.steps}: "
                                     "pass --steps to match, or another --out")
            if done != cfg.steps:  # not trained yet, or stopped short: train, resuming from the last checkpoint
                if cfg.data is None or not Path(cfg.data).is_dir():
                    raise BenchmarkError(f"--data {cfg.data}: no such dataset directory (needed to train {key})")
                from swim_vla.train import train

                train(conf, train_dir, data_dir=cfg.data, steps=cfg.steps, resume=True, progress=cfg.progress)
        scores: dict[str, dict[str, list[int]]] = {}
        query_ms: list[float] = []
        for ph in cfg.phrasings:
            edir = mdir / f"eval_{ph}"
            ident = _identity(ckpt)
            rows = _finished_eval(edir, cfg, ident)
            if rows is None:
                evaluate_policy(ckpt, edir, list(cfg.tasks), "test", cfg.conditions, seed=cfg.seed,
                                progress=cfg.progress, phrasing=ph)
                (edir / "checkpoint.json").write_text(json.dumps(ident))
                rows = _finished_eval(edir, cfg, ident)
                assert rows is not None
            scores[ph] = {t: [sum(r["success"] for r in rows if r["task"] == t),
                              sum(r["task"] == t for r in rows)] for t in cfg.tasks}
            query_ms += [r["policy_ms_per_query"] for r in rows]
        res = MethodResult(key, conf.method, str(ckpt), scores, steps=_steps_of(ckpt),
                           query_ms_p50=float(np.median(query_ms)) if query_ms else None)
        res.train_minutes, res.samples_per_s = _training_figures(train_dir / "metrics.csv")
        results.append(res)
    write_report(results, out, cfg)
    return results


def _flat(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_flat(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def _check_taken(key: str, ckpt: Path, conf, conf_path: Path, steps: int) -> None:
    """A taken checkpoint stands in for training ``<method>.yaml`` only if it *is* that training:
    the same config (its name aside) and the same number of steps; otherwise the table would
    compare recipes, not methods."""
    from swim_vla.configuration_swim_vla import SwimVLAConfig

    if not conf_path.is_file():
        raise BenchmarkError(f"--take {key}={ckpt}: no config {conf_path} to check it against")
    want = _flat(SwimVLAConfig.from_yaml(conf_path).to_dict())
    have = _flat(conf.to_dict())
    diff = sorted(k for k in set(want) | set(have) if k != "name" and want.get(k) != have.get(k))
    if diff:
        shown = ", ".join(f"{k}: {have.get(k)!r} (config {want.get(k)!r})" for k in diff[:3])
        raise BenchmarkError(f"--take {key}={ckpt}: trained with another recipe than {conf_path} "
                             f"({len(diff)} keys differ: {shown}); retrain, or pass --configs with its config")
    done = _steps_of(ckpt)
    if done != steps:
        raise BenchmarkError(f"--take {key}={ckpt}: trained for {done} steps, not --steps {steps}")


def _data_fingerprint(data: Optional[str]) -> Optional[str]:
    """The fingerprint of ``--data`` (its episode index), or None if there is no dataset there."""
    index = Path(data) / "episodes.jsonl" if data else None
    if index is None or not index.is_file():
        return None
    from swim_demos import format as fmt

    return fmt.fingerprint_of(index.read_bytes())


def _check_same_data(cfg: BenchmarkConfig) -> None:
    """"Same data" for every method: a taken checkpoint must have been trained on ``--data`` (its
    fingerprint without the "+mirror" of a mirrored training set), or, with no dataset at
    ``--data``, on the same data as the other taken ones. Checked before anything is evaluated."""
    want = _data_fingerprint(cfg.data)
    seen: dict[str, str] = {}
    for key, ckpt in cfg.take.items():
        fp = _fingerprint_of(Path(ckpt))
        if not fp:
            continue  # no checkpoint there: read_checkpoint names the problem
        base = fp.split("+")[0]
        if want is not None and base != want:
            raise BenchmarkError(f"--take {key}={ckpt}: trained on dataset {fp}, not on --data {cfg.data} "
                                 f"({want}); retrain it there, or pass the --data it was trained on")
        seen.setdefault(base, key)
    if len(seen) > 1:
        (a, ka), (b, kb) = list(seen.items())[:2]
        raise BenchmarkError(f"--take: {ka} was trained on dataset {a} and {kb} on {b}; the table needs the "
                             "same data for every method")


def _steps_of(ckpt: Path) -> Optional[int]:
    try:
        return int(json.loads((ckpt / "meta.json").read_text())["step"])
    except (OSError, ValueError, KeyError):
        return None


def _fingerprint_of(ckpt: Path) -> str:
    try:
        return str(json.loads((ckpt / "meta.json").read_text()).get("dataset_fingerprint", ""))
    except (OSError, ValueError):
        return ""


def _identity(ckpt: Path) -> dict:
    """What an evaluation was of: the checkpoint's path, step and weights digest."""
    import hashlib

    digest = hashlib.sha256((ckpt / "model.safetensors").read_bytes()).hexdigest()
    return {"policy": str(ckpt), "step": _steps_of(ckpt), "weights_sha256": digest}


def _finished_eval(edir: Path, cfg: BenchmarkConfig, ident: dict) -> Optional[list[dict]]:
    """The rows of a finished evaluation of this very checkpoint, with the requested tasks and
    size, else None (rerun it)."""
    if not all((edir / f).is_file() for f in ("summary.md", "results.jsonl", "checkpoint.json")):
        return None
    try:
        if json.loads((edir / "checkpoint.json").read_text()) != ident:
            return None
    except ValueError:
        return None
    rows = [json.loads(ln) for ln in (edir / "results.jsonl").read_text().splitlines() if ln.strip()]
    from spirob.sampling import default_count

    for t in cfg.tasks:
        want = cfg.conditions or default_count(t, "test")
        if sum(r["task"] == t for r in rows) != want:
            return None
    return rows


def _training_figures(metrics_csv: Path) -> tuple[Optional[float], Optional[float]]:
    """(wall minutes over all resumed segments, mean samples/s) from a run's metrics.csv."""
    if not metrics_csv.is_file():
        return None, None
    rows = list(csv.DictReader(open(metrics_csv)))
    if not rows:
        return None, None
    total, last = 0.0, 0.0
    for r in rows:
        e = float(r["elapsed_s"])
        if e < last:  # a resumed segment restarts its clock
            total += last
        last = e
    total += last
    sps = [float(r["samples_per_s"]) for r in rows if r.get("samples_per_s")]
    return total / 60.0, float(np.mean(sps)) if sps else None


def _cell(k: int, n: int) -> str:
    lo, hi = wilson(k, n)
    return f"{k}/{n} = {100 * k / n:.0f} % ({100 * lo:.0f}-{100 * hi:.0f})" if n else "-"


def table_markdown(results: list[MethodResult], cfg: BenchmarkConfig, fingerprint: str = "") -> str:
    head = ["method"] + [f"{t} ({ph})" for ph in cfg.phrasings for t in cfg.tasks] + \
           ["paper % (" + " / ".join(cfg.tasks) + ")", "steps", "train min", "samples/s", "query p50 ms"]
    lines = ["# Simulation benchmark: held-out test conditions, SWIM virtual rollout (K = 8 of H = 15)", "",
             f"Same data{f' (fingerprint `{fingerprint}`)' if fingerprint else ''}, {cfg.steps} steps and seed "
             f"{cfg.seed} for every trained method; brackets: Wilson 95 % interval.", "",
             "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in results:
        cells = [r.method + ("" if r.key not in cfg.take else " (taken)")]
        for ph in cfg.phrasings:
            cells += [_cell(*r.scores[ph][t]) for t in cfg.tasks]
        paper = PAPER_SIM.get(r.method)
        cells.append(" / ".join(f"{paper[TASKS.index(t)]}" for t in cfg.tasks) if paper else "-")
        cells += [str(r.steps or "-"), f"{r.train_minutes:.1f}" if r.train_minutes else "-",
                  f"{r.samples_per_s:.0f}" if r.samples_per_s else "-",
                  f"{r.query_ms_p50:.0f}" if r.query_ms_p50 else "-"]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def write_report(results: list[MethodResult], out: Path, cfg: BenchmarkConfig) -> None:
    out.mkdir(parents=True, exist_ok=True)
    # what the checkpoints say they were trained on (a mirrored training set carries "+mirror")
    seen = sorted({_fingerprint_of(Path(r.checkpoint)) for r in results} - {""})
    fp = ", ".join(seen) or _data_fingerprint(cfg.data) or ""
    (out / "table.md").write_text(table_markdown(results, cfg, fp))
    (out / "table.json").write_text(json.dumps({"config": {**asdict(cfg)}, "dataset_fingerprint": fp,
                                                "methods": [asdict(r) for r in results]}, indent=2))
    plot_success(results, out / "success.png", cfg)


def plot_success(results: list[MethodResult], path: Path, cfg: BenchmarkConfig) -> None:
    """Grouped bars per task: each method's held-out success (train phrasings) with its Wilson
    interval, and the paper's figure as a black tick."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ph = cfg.phrasings[0]
    fig, ax = plt.subplots(figsize=(8, 3.8))
    w = 0.8 / max(1, len(results))
    for i, r in enumerate(results):
        xs, ys, lo, hi = [], [], [], []
        for j, t in enumerate(cfg.tasks):
            k, n = r.scores[ph][t]
            a, b = wilson(k, n)
            xs.append(j + (i - (len(results) - 1) / 2) * w)
            ys.append(100 * k / max(n, 1))
            lo.append(ys[-1] - 100 * a)
            hi.append(100 * b - ys[-1])
            paper = PAPER_SIM.get(r.method)
            if paper:
                ax.plot([xs[-1] - w / 2.5, xs[-1] + w / 2.5], [paper[TASKS.index(t)]] * 2, color="k", lw=2)
        ax.bar(xs, ys, width=w * 0.9, yerr=[lo, hi], capsize=3, label=r.method)
    ax.set_xticks(range(len(cfg.tasks)), cfg.tasks)
    ax.set_ylabel(f"success [%] ({ph} phrasings)")
    ax.set_ylim(0, 105)
    ax.set_title("held-out test conditions; black ticks: the paper's Table III")
    ax.legend(fontsize=8, loc="lower left")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
