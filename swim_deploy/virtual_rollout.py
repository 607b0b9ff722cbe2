"""Command-sequence construction by iterative virtual rollout (SWIM, Eq. 7-9 of the paper).

The policy sees the rendered virtual scene, the instruction and the simulated tendon lengths,
predicts H commands, the first K are executed in MuJoCo, and the executed commands are appended
to U. The loop ends at task completion (the virtual world can judge it; the physical robot
cannot) or after ``max_steps`` commands. Nothing here touches the physical robot.

``plan_sequence`` adds what only a virtual world allows: a plan that fails there can be tried
again, with other diffusion samples, before anything moves (``tries``; 1 = the paper's SWIM).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable, Protocol

import numpy as np

from spirob.env import Observation, SpiRobEnv
from spirob.scene import SceneSpec
from spirob.success import SuccessResult, evaluate

from .temporal_ensemble import TemporalEnsemble

#: Paper defaults: H = 15 predicted, K = 8 executed per query, 10 Hz.
EXECUTE_STEPS = 8
#: Longest sequence built; the experts' longest demonstrations are well under this (10 s).
MAX_STEPS = 100
#: Try k of a plan seeds its queries from ``seed + k * TRY_SEED_STRIDE``: a try queries at most
#: max_steps times, so below 10 000 steps tries share no diffusion sample; try 0 is the single-try plan.
TRY_SEED_STRIDE = 10_000


class ChunkPolicy(Protocol):
    """What the rollout needs from a policy (``swim_vla.Policy`` satisfies it)."""

    def predict(self, image: np.ndarray, instruction: str, tendon_lengths: np.ndarray, seed: int | None = None,
                previous_tendon_lengths: np.ndarray | None = None, step: int | None = None,
                previous_command: np.ndarray | None = None):
        """``previous_tendon_lengths``: one 0.1 s step before ``tendon_lengths`` (None at rest);
        ``step``: the commands executed since the episode began (the episode clock);
        ``previous_command``: the last command executed (zeros before the first)."""


@dataclass
class RolloutResult:
    """The sequence U and what happened while building it."""

    commands: np.ndarray  # (T, 2) the executed commands, in order: the sequence sent to the robot
    success: bool  # the virtual world's verdict on the final configuration
    result: SuccessResult
    queries: int
    steps_to_success: int | None  # first chunk boundary at which the task was complete (also when
    # the rollout went on: ``success`` then says whether it still was at the end)
    policy_seconds: float  # time spent inside policy queries
    anchors: list[np.ndarray] = field(default_factory=list)  # VSP predictions per query (diagnostics)


def virtual_rollout(
    policy: ChunkPolicy,
    spec: SceneSpec,
    env: SpiRobEnv | None = None,
    execute_steps: int = EXECUTE_STEPS,
    max_steps: int = MAX_STEPS,
    stop_on_success: bool = True,
    seed: int = 0,
    on_step: Callable[[Observation, np.ndarray], None] | None = None,
    on_query: Callable[[Observation, object], None] | None = None,
    render_between_queries: bool = False,
    ensemble: float | None = None,
    judge_every: int | None = None,
) -> RolloutResult:
    """Build the complete command sequence for ``spec`` by querying ``policy`` in simulation.

    ``on_query(obs, answer)`` sees each query's input and answer, ``on_step(obs, command)`` each
    executed command and the observation after it (a dataflow node records them this way).
    Only the frames the policy reads are rendered (the one before each query): rendering is most
    of a step's cost and does not touch the physics, so U is the same either way;
    ``render_between_queries`` renders every step's observation too (``obs.image`` in ``on_step``).
    ``ensemble``: the decay m of a temporal ensemble (``temporal_ensemble``): each executed command
    is the weighted mean of every chunk's prediction of its step, not the newest chunk's alone
    (None: off, the paper's). ``judge_every``: the virtual world judges completion every that many
    steps instead of at each query's end (None; 8 at K = 8 is the same): runs that query at another
    K are then judged where the paper's K = 8 would be.
    """
    if execute_steps < 1:
        raise ValueError(f"execute_steps must be >= 1, got {execute_steps}")
    if max_steps < 1:
        raise ValueError(f"max_steps must be >= 1, got {max_steps}")
    if judge_every is not None and judge_every < 1:
        raise ValueError(f"judge_every must be >= 1, got {judge_every}")
    blend = TemporalEnsemble(ensemble) if ensemble is not None else None
    env = env if env is not None else SpiRobEnv(render=True)
    renders = env.render_enabled
    try:
        return _rollout(policy, spec, env, execute_steps, max_steps, stop_on_success, seed, on_step, on_query,
                        render_between_queries, renders, blend, judge_every)
    finally:
        env.render_enabled = renders  # left as it was, whatever happens inside


def _rollout(policy: ChunkPolicy, spec: SceneSpec, env: SpiRobEnv, execute_steps: int, max_steps: int,
             stop_on_success: bool, seed: int, on_step, on_query, render_between_queries: bool,
             renders: bool, blend: TemporalEnsemble | None, judge_every: int | None) -> RolloutResult:
    obs = env.reset(spec)
    previous = None  # the tendon lengths one step before the observation (at rest: none)
    executed: list[np.ndarray] = []
    anchors: list[np.ndarray] = []
    queries, policy_s, done_at = 0, 0.0, None
    while len(executed) < max_steps:
        t0 = time.perf_counter()
        out = policy.predict(obs.image, spec.instruction, obs.tendon_lengths, seed=seed + queries,
                             previous_tendon_lengths=previous, step=len(executed),
                             previous_command=executed[-1] if executed else np.zeros(2, np.float32))
        policy_s += time.perf_counter() - t0
        queries += 1
        if getattr(out, "anchors", None) is not None:
            anchors.append(np.asarray(out.anchors))
        if on_query is not None:
            on_query(obs, out)
        chunk = np.asarray(out.commands, dtype=np.float64)
        if chunk.ndim != 2 or chunk.shape[1] != 2 or chunk.shape[0] < execute_steps:
            raise ValueError(f"policy returned a chunk of shape {chunk.shape}; need (>= {execute_steps}, 2)")
        todo = chunk[: min(execute_steps, max_steps - len(executed))]
        if blend is not None:
            blend.add(len(executed), chunk)
            todo = np.stack([blend.command(len(executed) + i) for i in range(len(todo))])
        for i, command in enumerate(todo):
            command = np.clip(command, env.command_low, env.command_high)
            env.render_enabled = renders and (render_between_queries or i == len(todo) - 1)
            previous = np.array(obs.tendon_lengths)
            obs = env.step(command)
            executed.append(command.astype(np.float32))
            if on_step is not None:
                on_step(obs, command)
            judge_now = (i == len(todo) - 1) if judge_every is None else len(executed) % judge_every == 0
            if judge_now and done_at is None and evaluate(spec, env.body_state()).success:
                done_at = len(executed)  # judged where the loop would stop
                if stop_on_success:
                    break
        if done_at is not None and stop_on_success:
            break
    result = evaluate(spec, env.body_state())
    return RolloutResult(
        commands=np.stack(executed) if executed else np.zeros((0, 2), np.float32),
        success=result.success,
        result=result,
        queries=queries,
        steps_to_success=done_at,
        policy_seconds=policy_s,
        anchors=anchors,
    )


@dataclass
class PlanResult:
    """The sequence to send and the tries that led to it."""

    tries: list[RolloutResult]  # every try made, in order (the last is the chosen one or a failure)
    chosen: int  # index into ``tries`` of the plan whose U is sent

    @property
    def result(self) -> RolloutResult:
        return self.tries[self.chosen]

    @property
    def success(self) -> bool:
        return self.result.success

    @property
    def queries(self) -> int:
        """Policy queries over all tries."""
        return sum(t.queries for t in self.tries)

    @property
    def policy_seconds(self) -> float:
        return sum(t.policy_seconds for t in self.tries)


def plan_sequence(
    policy: ChunkPolicy,
    spec: SceneSpec,
    env: SpiRobEnv | None = None,
    execute_steps: int = EXECUTE_STEPS,
    max_steps: int = MAX_STEPS,
    tries: int = 1,
    stop_on_success: bool = True,
    seed: int = 0,
    on_try: Callable[[int, int], None] | None = None,
    **callbacks,
) -> PlanResult:
    """SWIM's plan with up to ``tries`` virtual rollouts: the first whose virtual verdict is a
    success is sent; if none is, the first try's U is (exactly the single-try plan, so more tries
    never send a plan the single try would not have, unless it passed virtually).

    Only the virtual world judges here; on a robot its verdict is a prediction, which is what
    ``swim-flow trials`` measures against the referee. ``on_try(k, seed)`` is called before try k;
    ``callbacks`` (``on_step``, ``on_query``, ``render_between_queries``, ``ensemble``,
    ``judge_every``) go to every try.
    """
    if tries < 1:
        raise ValueError(f"tries must be >= 1, got {tries}")
    env = env if env is not None else SpiRobEnv(render=True)
    made: list[RolloutResult] = []
    for k in range(tries):
        try_seed = seed + k * TRY_SEED_STRIDE
        if on_try is not None:
            on_try(k, try_seed)
        made.append(virtual_rollout(policy, spec, env, execute_steps, max_steps, stop_on_success, try_seed,
                                    **callbacks))
        if made[-1].success:
            return PlanResult(made, k)
    return PlanResult(made, 0)
