"""Does the policy go where the instruction says? The first chunk's bending side, per scene.

Why this measure: a failed reach or grasp of the shipped checkpoints is rarely a near miss; the
body bends to the wrong side from the first chunk on (docs/policy.md). The side of a chunk is the
sign of sum(u_left - u_right) (a dominant left tendon bends the body to the left, +y); the side
the instruction asks for is the target's (sign of its y) or, in packing, the named direction.

For every held-out condition the policy is queried once on the reset observation (the query that
starts both deployments). For reaching/grasping scenes with an object on the other side of the
robot, the instruction is also *renamed* to that object: a policy that grounds the instruction
bends the other way. In packing the direction word is flipped ("left" <-> "right") the same way,
and the side the reset curve already bends to is recorded: a policy that reads the image instead
of the word follows the start bend. Rows are broken down by task, shape, colour, bearing and layout; with an
evaluation's ``results.jsonl`` the outcome of each rollout is joined in.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Optional

import numpy as np
from tqdm import tqdm

from spirob.sampling import sample_conditions
from spirob.scene import Direction, SceneSpec, Task
from swim_demos.mirror import mirror_instruction

#: a chunk whose tendon difference is below this (N m summed over the chunk) bends to no side
SIDE_DEADBAND = 1e-3
#: objects closer than this to the robot's axis (m) are on neither side
AXIS_BAND = 0.02
#: The first chunk is asked for at reset: nothing sent yet (what previous_command checkpoints read).
AT_REST = np.zeros(2, np.float32)


@dataclass
class GroundingRow:
    condition_id: str
    task: str
    instruction: str
    wanted: int  # +1 left, -1 right
    chosen: int  # side of the first chunk: +1, -1, or 0 (no clear side)
    shape: str = ""
    colour: str = ""
    bearing_deg: float = 0.0  # target bearing from the base's axis, + to the left
    other_side_object: bool = False  # a distractor on the other side of the axis
    renamed_to: str = ""  # the other-side object the instruction was renamed to
    renamed_chosen: Optional[int] = None  # the first chunk's side under the renamed instruction
    success: Optional[bool] = None  # from an evaluation's results.jsonl, when given
    sequence_side: Optional[int] = None  # side of that rollout's whole command sequence U
    located_px: Optional[float] = None  # error of the policy's own target estimate (locator / grounding head), px
    located_side: Optional[int] = None  # side of the robot's axis that estimate lies on (+1 left)
    start_bend: Optional[int] = None  # packing: side the reset curve bends to (sign of its summed joints)

    @property
    def right_side(self) -> bool:
        return self.chosen == self.wanted


def chunk_side(commands: np.ndarray) -> int:
    """+1 (left), -1 (right) or 0 from a (H, 2) torque chunk."""
    d = float(np.sum(commands[:, 0] - commands[:, 1]))
    return 0 if abs(d) < SIDE_DEADBAND else (1 if d > 0 else -1)


def wanted_side(spec: SceneSpec) -> int:
    if spec.task is Task.PACKING:
        return 1 if spec.direction is Direction.LEFT else -1
    return 1 if spec.target.y > 0 else -1


def diagnose(policy_dir: str | Path, tasks: tuple[str, ...] = ("packing", "reaching", "grasping"),
             conditions: Optional[int] = None, eval_results: Optional[str | Path] = None,
             progress: bool = True, seed: int = 0) -> list[GroundingRow]:
    from spirob.env import SpiRobEnv
    from swim_vla.policy import Policy

    policy = Policy.load(policy_dir)
    outcomes = {}
    if eval_results:
        for ln in Path(eval_results).read_text().splitlines():
            if ln.strip():
                r = json.loads(ln)
                u = np.asarray(r.get("commands") or np.zeros((0, 2)), dtype=float).reshape(-1, 2)
                outcomes[r["condition_id"]] = (bool(r["success"]), chunk_side(u) if len(u) else None)
    env = SpiRobEnv(render=True)
    specs = [s for t in tasks for s in sample_conditions(Task(t), "test", n=conditions)]
    rows = []
    for spec in tqdm(specs, desc="grounding", disable=not progress, unit="cond"):
        obs = env.reset(spec)
        first = policy.predict(obs.image, spec.instruction, obs.tendon_lengths, seed=seed, step=0, previous_command=AT_REST).commands
        success, seq_side = outcomes.get(spec.condition_id, (None, None))
        row = GroundingRow(spec.condition_id, spec.task.value, spec.instruction, wanted_side(spec), chunk_side(first),
                           success=success, sequence_side=seq_side)
        if spec.task is Task.PACKING:
            row.start_bend = int(np.sign(sum(spec.robot.reset_joints)))
            flipped = mirror_instruction(spec.instruction)
            if flipped != spec.instruction:
                renamed = policy.predict(obs.image, flipped, obs.tendon_lengths, seed=seed, step=0, previous_command=AT_REST).commands
                row.renamed_to, row.renamed_chosen = ("right" if row.wanted > 0 else "left"), chunk_side(renamed)
        tgt = spec.target
        if tgt is not None:
            row.shape, row.colour = tgt.shape.value, tgt.colour.value
            row.bearing_deg = math.degrees(math.atan2(tgt.y, tgt.x))
            others = [o for o in spec.objects if o is not tgt and o.y * tgt.y < 0 and abs(o.y) > AXIS_BAND
                      and o.name != tgt.name]
            row.other_side_object = bool(others)
            est = policy.locate(obs.image, spec.instruction, obs.tendon_lengths)
            if est is not None:
                true = env.project(np.array([[tgt.x, tgt.y]]), z=tgt.height)[0]
                row.located_px = float(np.linalg.norm((est - true) * np.array(obs.image.shape[1::-1])))
                # the estimate back on the table (at the target's height): which side of the axis y = 0
                row.located_side = int(np.sign(env.unproject(est[None], z=tgt.height)[0, 1]))
            if others and tgt.name in spec.instruction:
                other = max(others, key=lambda o: abs(o.y))
                text = spec.instruction.replace(tgt.name, other.name)
                renamed = policy.predict(obs.image, text, obs.tendon_lengths, seed=seed, step=0, previous_command=AT_REST).commands
                row.renamed_to, row.renamed_chosen = other.name, chunk_side(renamed)
        rows.append(row)
    env.close()
    return rows


def _frac(rows: list[GroundingRow]) -> str:
    k = sum(r.right_side for r in rows)
    return f"{k}/{len(rows)}" if rows else "-"


def _wins(rows: list[GroundingRow]) -> str:
    """Successes among rows with a joined outcome ("-" without an evaluation)."""
    return f"{sum(r.success for r in rows)}/{len(rows)}" if rows else "-"


def _seq(rows: list[GroundingRow]) -> str:
    sel = [r for r in rows if r.sequence_side is not None]
    return f"{sum(r.sequence_side == r.wanted for r in sel)}/{len(sel)}" if sel else "-"


def _bearing_bin(deg: float) -> str:
    a = abs(deg)
    return "< 15 deg" if a < 15 else "15-30 deg" if a < 30 else ">= 30 deg"


def report(rows: list[GroundingRow], title: str) -> str:
    """Markdown: right-side rate of the first chunk per breakdown, the rename test, outcome by side."""
    out = [f"# First-chunk grounding: {title}", "",
           "Right side = the first chunk (on the reset observation) bends towards the target / named direction. "
           "(The grasping expert often swings away first: judge grasping by the whole sequence U.)", ""]
    tasks = [t for t in ("packing", "reaching", "grasping") if any(r.task == t for r in rows)]
    out += ["| task | right side | bends to no side | renamed instruction: follows / stays / no side |"
            " success when right side | success when wrong side | whole sequence U right side |",
            "|---|---|---|---|---|---|---|"]
    for t in tasks:
        sel = [r for r in rows if r.task == t]
        ren = [r for r in sel if r.renamed_chosen is not None]
        follow = sum(r.renamed_chosen == -r.chosen != 0 for r in ren)
        stay = sum(r.renamed_chosen == r.chosen != 0 for r in ren)
        rs = [r for r in sel if r.success is not None and r.right_side]
        ws = [r for r in sel if r.success is not None and not r.right_side]
        out.append(f"| {t} | {_frac(sel)} | {sum(r.chosen == 0 for r in sel)} | "
                   + (f"{follow} / {stay} / {len(ren) - follow - stay} of {len(ren)}" if ren else "-")
                   + f" | {_wins(rs)} | {_wins(ws)} | "
                   + _seq(sel) + " |")
    out.append("")
    loc = [r for r in rows if r.located_px is not None]
    if loc:
        out += ["The policy's own estimate of where the named target is (locator keypoint or grounding head), "
                "on the reset observation:", "",
                "| task | median error px | mean error px | estimate on the target's side |", "|---|---|---|---|"]
        for t in tasks:
            sel = [r for r in loc if r.task == t]
            if sel:
                e = np.array([r.located_px for r in sel])
                out.append(f"| {t} | {np.median(e):.1f} | {e.mean():.1f} | "
                           f"{sum(r.located_side == r.wanted for r in sel)}/{len(sel)} |")
        out.append("")
    pack = [r for r in rows if r.task == "packing" and r.start_bend is not None]
    if pack:
        out += ["Packing: does the first chunk read the direction word or the reset curve? (start bend = the side "
                "the body already bends to at reset)", "",
                "| start bend | scenes | right side | first chunk bends with the start bend | success |",
                "|---|---|---|---|---|"]
        for label, sel in (("towards the asked side", [r for r in pack if r.start_bend == r.wanted]),
                           ("against the asked side", [r for r in pack if r.start_bend == -r.wanted]),
                           ("straight", [r for r in pack if r.start_bend == 0])):
            if sel:
                done = [r for r in sel if r.success is not None]
                out.append(f"| {label} | {len(sel)} | {_frac(sel)} | {sum(r.chosen == r.start_bend for r in sel)}/{len(sel)} | "
                           f"{_wins(done)} |")
        out.append("")
    for label, key in (("wanted side", lambda r: "left" if r.wanted > 0 else "right"),
                       ("target shape", lambda r: r.shape), ("target colour", lambda r: r.colour),
                       ("target bearing", lambda r: _bearing_bin(r.bearing_deg)),
                       ("layout", lambda r: "object on the other side" if r.other_side_object else "no object on the other side")):
        groups = sorted({key(r) for r in rows if r.task != "packing" or label == "wanted side"})
        if not groups or groups == [""]:
            continue
        out += [f"| {label} | " + " | ".join(tasks) + " |", "|---|" + "---|" * len(tasks)]
        for g in groups:
            cells = [_frac([r for r in rows if r.task == t and key(r) == g and (t != "packing" or label == "wanted side")])
                     for t in tasks]
            out.append(f"| {g} | " + " | ".join(cells) + " |")
        out.append("")
    return "\n".join(out)


def write(rows: list[GroundingRow], out_dir: str | Path, title: str) -> Path:
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    with open(out / "grounding.jsonl", "w") as fh:
        for r in rows:
            fh.write(json.dumps(asdict(r)) + "\n")
    (out / "grounding.md").write_text(report(rows, title))
    return out / "grounding.md"
