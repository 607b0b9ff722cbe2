"""Physical trials on the twin: n held-out conditions, one deployment dataflow, the paper's table.

The harness plays the experimenter of the paper's physical evaluation. It keeps one twin rig up
for all trials (a robot is not rebuilt between trials), and for each trial: lays the condition's
objects out and resets the robot through the experimenter channel, runs the deployment dataflow
unchanged except for configuration (the twin's camera URL and CAN endpoint, the trial's task,
instruction and reset pose, the emulated policy latency), and asks the referee for its verdict.
The deployment never sees the verdict: the harness appends it, with the true body shape sampled
during the run, to the trial's recording afterwards.

Outputs in ``out/``: ``trial-XX.rrd`` and ``trial-XX.yaml`` (the exact dataflow that ran),
``results.jsonl``, ``summary.md`` (successes with Wilson 95 % intervals, in the form of the paper's
physical table) and ``outcomes.png``.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from swim_deploy.evaluate import wilson  # noqa: F401  (re-exported: the trials table's interval)
from swim_flow import safe_yaml
from swim_flow.errors import UserError

#: the paper's physical table (successes of 20), for side-by-side reports
PAPER = {"direct": {"packing": 15, "reaching": 8, "grasping": 5},
         "swim": {"packing": 20, "reaching": 16, "grasping": 15}}


class TrialsError(UserError, ValueError):
    """A trials request that cannot run (bad dataflow, task, counts)."""


@dataclass
class TrialsConfig:
    dataflow: str
    task: str
    n: int = 20
    out: str = "runs/trials"
    extra_latency_ms: float | None = None  # None: as the dataflow says
    split: str = "test"
    start: int = 0
    seed: int = 0
    timeout_s: float = 180.0
    fps: float | None = 20.0  # 2 cores sustain 20 Hz with 2x headroom (benchmarks/twin.py); the C920 does 30
    extra_sets: list[str] = field(default_factory=list)


@dataclass
class TrialResult:
    index: int
    condition_id: str
    instruction: str
    success: bool
    reason: str
    metrics: dict
    exit_code: int
    wall_s: float
    planning_s: float | None
    execution_s: float | None
    policy_ms: list[float]
    marker_xy: list[float]
    recording: str
    error: str = ""

    def row(self) -> dict:
        return self.__dict__.copy()


def _sets_comment(sets: list[str]) -> str:
    """The overrides a trial ran with, at the head of its dataflow file (they go to `swim-flow run`
    as --set, so the file alone would not say them): a replay needs the same."""
    if not sets:
        return ""
    return "# swim-flow trials ran this file with: " + " ".join(f"--set {s}" for s in sets) + "\n"


def deployment_name(flow: dict) -> str:
    kinds = {n.get("node") for n in flow.get("nodes", [])}
    return "swim" if "virtual_world" in kinds else "direct"


def trial_flow(flow: dict, spec, rig_urls: dict, extra_latency_ms: float | None) -> dict:
    """The deployment dataflow configured for one trial on the harness's twin (never its internals)."""
    from spirob.env import SpiRobEnv

    home = SpiRobEnv(render=False).reset(spec).tendon_lengths.astype(float).round(8).tolist()
    out = {**flow, "nodes": []}
    for node in flow["nodes"]:
        kind = node.get("node")
        if kind == "twin":
            continue  # the harness's twin plays the robot
        node = {**node, "params": dict(node.get("params") or {})}
        p = node["params"]
        if kind == "camera":
            p["source"] = rig_urls["camera"]
        elif kind == "can_motor":
            p.update(interface="swim_zenoh", channel="twin", endpoint=rig_urls["can"], home_lengths=home)
        elif kind == "segmenter":
            p.update(task=spec.task.value, instruction=spec.instruction, reset_joints=list(spec.robot.reset_joints))
        elif kind == "policy":
            if "instruction" in p or not any(n.get("node") == "virtual_world" for n in flow["nodes"]):
                p["instruction"] = spec.instruction
            if extra_latency_ms is not None:
                p["extra_latency_ms"] = float(extra_latency_ms)
        out["nodes"].append(node)
    out["name"] = f"{flow['name']}-trial"
    out["recording"] = {**(flow.get("recording") or {}), "enabled": True}
    return out


class TruthSampler:
    """Samples the twin's true backbone at 10 Hz during a trial (for the recording, not the run)."""

    def __init__(self, client) -> None:
        self.client, self.samples = client, []
        self._stop = threading.Event()
        self._t = threading.Thread(target=self._loop, daemon=True)

    def __enter__(self) -> "TruthSampler":
        self._t.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._t.join(2)

    def _loop(self) -> None:
        while not self._stop.is_set():
            try:
                t = self.client.truth()
                self.samples.append((time.time_ns(), np.asarray(t["backbone"]), np.asarray(t["applied_torque"])))
            except Exception:
                pass
            self._stop.wait(0.1)


def append_referee(rrd: Path, verdict: dict, truth: list, recording_id: str, kind: str) -> None:
    """Rewrite ``rrd`` with the referee's verdict and the sampled true body shape added."""
    import rerun as rr
    from rerun.chunk import RrdReader

    tmp = rrd.with_suffix(".tmp.rrd")
    rec = rr.RecordingStream("swim-flow", recording_id=recording_id)
    from swim_deploy.blueprints import deployment_blueprint

    rec.save(str(tmp), default_blueprint=deployment_blueprint(kind))
    rec.send_chunks(list(RrdReader(rrd).stream()))
    for t_ns, backbone, torque in truth:
        rec.set_time("wall_time", timestamp=np.datetime64(t_ns, "ns"))
        # drawn as the camera shows the table: image right = -y, image up = +x (view y grows down)
        rec.log("/referee/backbone", rr.LineStrips2D([np.column_stack([-backbone[:, 1], -backbone[:, 0]])]))
        rec.log("/referee/applied_torque", rr.Scalars(torque))
    rec.set_time("wall_time", timestamp=np.datetime64(time.time_ns(), "ns"))
    rec.log("/referee/verdict", rr.TextDocument(json.dumps(verdict, indent=1)))
    rec.log("/referee/success", rr.Scalars([1.0 if verdict["success"] else 0.0]))
    rec.flush()
    rec.disconnect()
    tmp.replace(rrd)


def _plan_and_latency(rrd: Path) -> tuple[float | None, float | None, list[float]]:
    from swim_flow.rrd import rows

    plan = rows(rrd, "virtual_world/plan", "TextDocument:text")
    planning = execution = None
    if plan:
        text = plan[0][1]
        data = json.loads(text[0] if isinstance(text, list) else text)
        planning, execution = data["planning_s"], data["execution_s"]
    lat = [float(v[2]) for _, v in rows(rrd, "policy/latency", "Scalars:scalars")]
    if execution is None:
        executed = rows(rrd, "motors/executed", "Scalars:scalars")
        if executed:
            execution = (executed[-1][0] - executed[0][0]) / 1e9
    return planning, execution, lat


def run_trials(cfg: TrialsConfig, progress: bool = True) -> list[TrialResult]:
    """Run ``cfg.n`` trials of ``cfg.dataflow`` on one twin; write recordings, table and plot."""
    import yaml
    from tqdm import tqdm

    from spirob.sampling import default_count, get_condition
    from swim_flow.transport import free_port
    from swim_hardware.can_zenoh import ZenohCanBus
    from swim_twin.config import load
    from swim_twin.experimenter import ExperimenterClient
    from swim_twin.rig import TwinRig

    from swim_deploy.evaluate import _marker

    if cfg.task not in ("packing", "reaching", "grasping"):
        raise TrialsError(f"--task: unknown task {cfg.task!r}")
    total = default_count(cfg.task, cfg.split)
    if not 1 <= cfg.n or cfg.start + cfg.n > total:
        raise TrialsError(f"--n {cfg.n} from --start {cfg.start}: the {cfg.split} split has {total} {cfg.task} conditions")
    from swim_flow.dataflow import load as load_dataflow

    load_dataflow(cfg.dataflow, cfg.extra_sets)  # refuses a bad dataflow or --set with every problem named
    _physical_priority()
    flow = safe_yaml.load(cfg.dataflow)
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    bus = ZenohCanBus(channel="twin", endpoint=endpoint, listen=True)
    rig = TwinRig(load(), bus, fps=cfg.fps)
    first = get_condition(cfg.task, cfg.split, cfg.start)
    rig.start(first, placement_seed=cfg.seed + cfg.start)
    ex = ExperimenterClient(rig.experimenter_url)
    urls = {"camera": rig.camera_url, "can": endpoint}
    results: list[TrialResult] = []
    swim_flow_cli = Path(sys.executable).with_name("swim-flow")
    bar = tqdm(range(cfg.start, cfg.start + cfg.n), desc=f"{deployment_name(flow)} {cfg.task}", disable=not progress)
    ok = 0
    try:
        with open(out / "results.jsonl", "w") as fh:
            for i in bar:
                spec = get_condition(cfg.task, cfg.split, i)
                ex.layout(spec, placement_seed=cfg.seed + i)
                ex.reset()
                time.sleep(0.3)  # the person steps back; the camera shows the laid-out scene
                tflow = trial_flow(flow, spec, urls, cfg.extra_latency_ms)
                fpath = out / f"trial-{i:02d}.yaml"
                fpath.write_text(_sets_comment(cfg.extra_sets) + yaml.safe_dump(tflow, sort_keys=False))
                rrd = out / f"trial-{i:02d}.rrd"
                run_id = f"{deployment_name(flow)}-{cfg.task}-{i:02d}-{time.strftime('%H%M%S')}"
                cmd = [str(swim_flow_cli), "run", str(fpath), "--record", str(rrd), "--run-id", run_id, "--quiet",
                       "--summary", str(out / f"trial-{i:02d}.summary.json")] + [a for s in cfg.extra_sets
                                                                                  for a in ("--set", s)]
                t0 = time.monotonic()
                with TruthSampler(ex) as sampler:
                    try:
                        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=cfg.timeout_s,
                                              preexec_fn=_deployment_priority)
                        rc, log = proc.returncode, proc.stdout + proc.stderr
                    except subprocess.TimeoutExpired as exc:
                        rc, log = 124, f"trial timed out after {cfg.timeout_s:g} s\n{exc.stdout or ''}"
                wall = time.monotonic() - t0
                (out / f"trial-{i:02d}.log").write_text(log)
                verdict = ex.verdict()
                if rrd.exists():
                    append_referee(rrd, verdict, sampler.samples, run_id, deployment_name(flow))
                    planning, execution, lat = _plan_and_latency(rrd)
                else:
                    planning = execution = None
                    lat = []
                err = "" if rc == 0 else _last_error(log)
                res = TrialResult(i, spec.condition_id, spec.instruction, bool(verdict["success"]) and rc == 0,
                                  verdict["reason"] if rc == 0 else f"run failed: {err}", verdict["metrics"], rc, wall,
                                  planning, execution, lat, _marker(spec, _nominal_env()), str(rrd), err)
                results.append(res)
                ok += res.success
                fh.write(json.dumps(res.row(), default=float) + "\n")
                fh.flush()
                bar.set_postfix_str(f"{ok}/{len(results)}")
    finally:
        rig.close()
        bus.shutdown()
    name = deployment_name(flow)
    latency = cfg.extra_latency_ms if cfg.extra_latency_ms is not None else _flow_latency(flow)
    (out / "summary.md").write_text(summary_table([(name, cfg.task, latency, results)]))
    plot_outcomes(results, out / "outcomes.png", f"{name} {cfg.task}")
    return results


#: the twin stands for the physical world, which a busy host cannot slow down: its threads run
#: ahead of the deployment's processes (whose motor loop itself runs at nice -5)
TWIN_NICE = -10


_BASE_NICE = 0


def _physical_priority() -> None:
    import logging
    import os

    global _BASE_NICE
    _BASE_NICE = os.nice(0)
    try:
        os.nice(TWIN_NICE)
    except OSError as exc:
        logging.getLogger("swim_twin.trials").warning(
            "cannot raise the twin's priority (%s): on a loaded machine its camera and controllers may stall",
            exc.strerror)


def _deployment_priority() -> None:
    """In the deployment's process (before exec): back to the priority the harness started with,
    and terminated with the harness (a trial without its twin must not linger)."""
    import ctypes
    import os
    import signal

    os.setpriority(os.PRIO_PROCESS, 0, _BASE_NICE)
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM, 0, 0, 0)  # PR_SET_PDEATHSIG
    except OSError:
        pass


_ENV = None


def _nominal_env():
    global _ENV
    if _ENV is None:
        from spirob.env import SpiRobEnv

        _ENV = SpiRobEnv(render=False)
    return _ENV


def _flow_latency(flow: dict) -> float:
    for n in flow["nodes"]:
        if n.get("node") == "policy":
            return float((n.get("params") or {}).get("extra_latency_ms", 0.0))
    return 0.0


def _last_error(log: str) -> str:
    lines = [ln for ln in log.splitlines() if "Error" in ln or "ERROR" in ln]
    return (lines[-1] if lines else log.strip().splitlines()[-1] if log.strip() else "no output")[-300:]


def summary_table(groups: list[tuple[str, str, float, list[TrialResult]]]) -> str:
    """Markdown: one row per (deployment, extra latency), one column per task, with the paper's numbers."""
    by: dict[tuple[str, float], dict[str, list[TrialResult]]] = {}
    for name, task, lat, res in groups:  # several runs of one cell (e.g. --start 0 and --start 10) add up
        cell = by.setdefault((name, lat), {}).setdefault(task, [])
        seen = {r.condition_id for r in cell}
        twice = sorted(seen.intersection(r.condition_id for r in res))
        if twice:
            raise TrialsError(f"{name} {task} at {lat:.0f} ms: conditions counted twice ({', '.join(twice[:3])}...): "
                              "pass each trial's directory once")
        cell.extend(res)
    tasks = ["packing", "reaching", "grasping"]
    lines = ["| deployment | emulated extra latency | " + " | ".join(tasks) + " |",
             "|---|---|" + "---|" * len(tasks)]
    for (name, lat), per in sorted(by.items()):
        cells = []
        for t in tasks:
            res = per.get(t)
            if not res:
                cells.append("-")
                continue
            k, n = sum(r.success for r in res), len(res)
            lo, hi = wilson(k, n)
            cells.append(f"{k}/{n} ({100 * lo:.0f}-{100 * hi:.0f} %)")
        lines.append(f"| {name} (twin) | {lat:.0f} ms | " + " | ".join(cells) + " |")
    for name in ("direct", "swim"):
        lines.append(f"| {name} (paper, real robot) | ~700 ms | "
                     + " | ".join(f"{PAPER[name][t]}/20" for t in tasks) + " |")
    return "\n".join(lines) + "\n\nSuccesses of n trials; brackets: Wilson 95 % interval.\n"


def plot_outcomes(results: list[TrialResult], path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from spirob.scene import DEFAULT_WORKSPACE as ws

    fig, ax = plt.subplots(figsize=(4.4, 4.4))
    xy = np.array([r.marker_xy for r in results]).reshape(-1, 2)
    good = np.array([r.success for r in results], dtype=bool)
    ax.scatter(-xy[good, 1], xy[good, 0], c="tab:green", s=30, label="success")
    ax.scatter(-xy[~good, 1], xy[~good, 0], c="tab:red", marker="x", s=30, label="failure")
    ax.plot([0, 0], [0, 0.425], color="0.6", lw=3, zorder=0)
    ax.set_xlim(-ws.y_max, -ws.y_min)
    ax.set_ylim(ws.x_min, ws.x_max)
    ax.set_aspect("equal")
    ax.set_title(f"{title}: {good.sum()}/{len(results)}")
    ax.set_xlabel("-y [m] (image right)")
    ax.set_ylabel("x [m] (image up)")
    ax.legend(loc="lower left", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def load_results(out_dir: str | Path) -> list[TrialResult]:
    p = Path(out_dir) / "results.jsonl"
    if not p.is_file():
        raise TrialsError(f"{out_dir}: no results.jsonl (not a trials directory)")
    return [TrialResult(**json.loads(line)) for line in p.read_text().splitlines() if line.strip()]


def table_of(dirs: list[str]) -> str:
    """The combined table of several trials directories (each knows its dataflow and task)."""
    groups = []
    for d in dirs:
        res = load_results(d)
        first = Path(d) / f"trial-{res[0].index:02d}.yaml"
        flow = safe_yaml.load(first)
        task = res[0].condition_id.split("-")[0]
        groups.append((deployment_name(flow), task, _flow_latency(flow), res))
    return summary_table(groups)
