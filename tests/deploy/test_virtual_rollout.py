"""SWIM virtual rollout: K of H executed per query, U is exactly what was executed, and U replayed
open-loop on a fresh plant reproduces the virtual outcome (the premise of SWIM deployment)."""

from __future__ import annotations

import numpy as np
import pytest

from spirob.env import SpiRobEnv
from spirob.sampling import sample_conditions
from spirob.scene import Task
from spirob.success import evaluate
from swim_deploy.virtual_rollout import TRY_SEED_STRIDE, plan_sequence, virtual_rollout


class RampPolicy:
    """A deterministic chunk policy: ramps the instructed side's drive; records its queries."""

    def __init__(self, side: int, peak: float, horizon: int = 15):
        self.side, self.peak, self.horizon = side, peak, horizon
        self.queries: list[tuple[np.ndarray, str, np.ndarray]] = []
        self.previous: list[np.ndarray | None] = []
        self.steps: list[int | None] = []
        self.last_commands: list[np.ndarray] = []

    def predict(self, image, instruction, tendon_lengths, seed=None, previous_tendon_lengths=None, step=None,
                previous_command=None):
        self.queries.append((image.copy(), instruction, np.array(tendon_lengths)))
        self.previous.append(None if previous_tendon_lengths is None else np.array(previous_tendon_lengths))
        self.steps.append(step)
        self.last_commands.append(np.array(previous_command))
        k = len(self.queries)
        chunk = np.zeros((self.horizon, 2), np.float32)
        chunk[:, self.side] = self.peak * np.minimum(1.0, (8 * (k - 1) + np.arange(self.horizon)) / 40)

        class Out:
            commands, anchors = chunk, None

        return Out()


@pytest.fixture(scope="module")
def env():
    e = SpiRobEnv(render=True)
    yield e
    e.close()


def test_packing_rollout_builds_sequence_that_replays_open_loop(env):
    spec = next(s for s in sample_conditions(Task.PACKING, "test", n=6) if s.direction.value == "left")
    policy = RampPolicy(side=0, peak=0.12)
    res = virtual_rollout(policy, spec, env, execute_steps=8, max_steps=100)
    assert res.success and res.steps_to_success is not None
    assert len(res.commands) == 8 * res.queries == res.steps_to_success  # whole K-chunks, stop at completion
    # every query saw a fresh rendered frame and the simulated tendons, with the instruction
    assert all(q[0].shape == (256, 256, 3) and q[1] == spec.instruction for q in policy.queries)
    assert res.queries >= 2 and not np.allclose(policy.queries[0][2], policy.queries[1][2])  # tendons evolved
    # U executed open-loop on a separate plant gives the same verdict
    plant = SpiRobEnv(render=False)
    plant.reset(spec)
    for c in res.commands:
        plant.step(c)
    assert evaluate(spec, plant.body_state()).success


def test_each_query_gets_the_tendon_lengths_one_step_before_its_observation(env):
    spec = sample_conditions(Task.PACKING, "test", n=1)[0]
    policy = RampPolicy(side=0, peak=0.12)
    res = virtual_rollout(policy, spec, env, execute_steps=8, max_steps=24, stop_on_success=False)
    assert res.queries == 3 and policy.previous[0] is None  # at rest before the first command
    plant = SpiRobEnv(render=False)  # the same commands replayed: the lengths after steps 7 and 15
    plant.reset(spec)
    lengths = [plant.step(c).tendon_lengths for c in res.commands]
    for k in (1, 2):
        np.testing.assert_allclose(policy.queries[k][2], lengths[8 * k - 1], atol=1e-9)
        np.testing.assert_allclose(policy.previous[k], lengths[8 * k - 2], atol=1e-9)
    assert not np.allclose(policy.previous[1], policy.queries[1][2])  # the body was moving


def test_each_query_gets_the_commands_executed_before_it_as_the_episode_clock(env):
    spec = sample_conditions(Task.PACKING, "test", n=1)[0]
    policy = RampPolicy(side=0, peak=0.12)
    virtual_rollout(policy, spec, env, execute_steps=5, max_steps=17, stop_on_success=False)
    assert policy.steps == [0, 5, 10, 15]  # the last query's chunk is cut to the 2 steps left


def test_each_query_gets_the_last_command_executed_before_it(env):
    spec = sample_conditions(Task.PACKING, "test", n=1)[0]
    policy = RampPolicy(side=0, peak=0.4)  # asks for more than the drives take from the third chunk on
    res = virtual_rollout(policy, spec, env, execute_steps=5, max_steps=17, stop_on_success=False)
    np.testing.assert_array_equal(policy.last_commands[0], [0.0, 0.0])  # nothing sent yet
    for k in (1, 2, 3):
        np.testing.assert_array_equal(policy.last_commands[k], res.commands[5 * k - 1])
    assert 0 < policy.last_commands[1][0] < policy.last_commands[3][0]  # the ramp, as it was sent:
    assert policy.last_commands[3][0] == pytest.approx(env.command_high[0])  # clamped (asked: 0.2 N m)


def test_wrong_side_fails_and_runs_to_max_steps(env):
    spec = next(s for s in sample_conditions(Task.PACKING, "test", n=6) if s.direction.value == "left")
    res = virtual_rollout(RampPolicy(side=1, peak=0.12), spec, env, execute_steps=8, max_steps=30)
    assert not res.success and res.steps_to_success is None
    assert len(res.commands) == 30 and res.queries == 4  # 8 + 8 + 8 + 6


def test_bad_arguments(env):
    spec = sample_conditions(Task.PACKING, "test", n=1)[0]
    with pytest.raises(ValueError, match="execute_steps"):
        virtual_rollout(RampPolicy(0, 0.1), spec, env, execute_steps=0)
    with pytest.raises(ValueError, match="chunk of shape"):
        virtual_rollout(RampPolicy(0, 0.1, horizon=4), spec, env, execute_steps=8)


def test_rendering_only_the_queried_frames_changes_nothing_but_the_cost(env):
    spec = sample_conditions(Task.GRASPING, "test", n=1)[0]
    seen = {True: [], False: []}
    results = {}
    for every in (True, False):
        policy = RampPolicy(side=1, peak=0.1)
        results[every] = virtual_rollout(policy, spec, env, execute_steps=8, max_steps=30, stop_on_success=False,
                                         on_step=lambda obs, c, every=every: seen[every].append(obs.image is not None),
                                         render_between_queries=every)
        results[every].frames = [q[0] for q in policy.queries]
    np.testing.assert_array_equal(results[True].commands, results[False].commands)
    for a, b in zip(results[True].frames, results[False].frames):
        np.testing.assert_array_equal(a, b)  # the policy saw the very same frames
    assert all(seen[True]) and sum(seen[False]) == 4  # 30 steps: only the last of each chunk is rendered
    assert env.render_enabled  # the env is left as it was


class SeededPolicy(RampPolicy):
    """Packs left only from the seeds of try ``good`` on (other tries ramp the wrong side)."""

    def __init__(self, good: int):
        super().__init__(side=0, peak=0.12)
        self.good, self.seeds = good, []

    def predict(self, image, instruction, tendon_lengths, seed=None, previous_tendon_lengths=None, step=None,
                previous_command=None):
        self.seeds.append(seed)
        self.side = 0 if seed >= self.good * TRY_SEED_STRIDE else 1
        return super().predict(image, instruction, tendon_lengths, seed, previous_tendon_lengths, step,
                               previous_command)


def test_replanning_sends_the_first_try_that_succeeds_virtually(env):
    spec = next(s for s in sample_conditions(Task.PACKING, "test", n=6) if s.direction.value == "left")
    policy = SeededPolicy(good=2)
    started = []
    plan = plan_sequence(policy, spec, env, execute_steps=8, max_steps=40, tries=4, seed=5,
                         on_try=lambda k, seed: started.append((k, seed)))
    assert started == [(0, 5), (1, 5 + TRY_SEED_STRIDE), (2, 5 + 2 * TRY_SEED_STRIDE)]  # stops at the success
    assert [t.success for t in plan.tries] == [False, False, True] and plan.chosen == 2 and plan.success
    assert plan.queries == sum(t.queries for t in plan.tries) == 5 + 5 + plan.result.queries
    # each try queries from its own seed on, and the sent U is the successful try's
    assert policy.seeds[:5] == [5, 6, 7, 8, 9] and policy.seeds[10] == 5 + 2 * TRY_SEED_STRIDE
    assert np.all(plan.result.commands[:, 1] == 0) and plan.result.commands[:, 0].max() > 0
    plant = SpiRobEnv(render=False)
    plant.reset(spec)
    for c in plan.result.commands:
        plant.step(c)
    assert evaluate(spec, plant.body_state()).success


def test_when_no_try_succeeds_the_single_try_plan_is_sent(env):
    spec = next(s for s in sample_conditions(Task.PACKING, "test", n=6) if s.direction.value == "left")
    plan = plan_sequence(SeededPolicy(good=9), spec, env, execute_steps=8, max_steps=24, tries=3)
    single = virtual_rollout(SeededPolicy(good=9), spec, env, execute_steps=8, max_steps=24)
    assert len(plan.tries) == 3 and plan.chosen == 0 and not plan.success
    np.testing.assert_array_equal(plan.result.commands, single.commands)
    with pytest.raises(ValueError, match="tries must be >= 1"):
        plan_sequence(SeededPolicy(good=0), spec, env, tries=0)


class ReleasingPolicy(RampPolicy):
    """Ramps like ``RampPolicy`` for ``ramp_queries`` queries, then lets go (zero torque)."""

    def __init__(self, side: int, peak: float, ramp_queries: int):
        super().__init__(side, peak)
        self.ramp_queries = ramp_queries

    def predict(self, *args, **kwargs):
        out = super().predict(*args, **kwargs)
        if len(self.queries) > self.ramp_queries:
            out.commands = np.zeros_like(out.commands)
        return out


def test_a_rollout_that_goes_on_says_when_it_first_succeeded_and_whether_it_kept_it(env):
    spec = next(s for s in sample_conditions(Task.PACKING, "test", n=6) if s.direction.value == "left")
    stopped = virtual_rollout(RampPolicy(side=0, peak=0.12), spec, env, execute_steps=8, max_steps=100)
    assert stopped.success and stopped.steps_to_success == len(stopped.commands)
    n = stopped.steps_to_success
    kept = virtual_rollout(RampPolicy(side=0, peak=0.12), spec, env, execute_steps=8, max_steps=100,
                           stop_on_success=False)
    assert len(kept.commands) == 100 and kept.steps_to_success == n  # judged at the same chunk end
    np.testing.assert_array_equal(kept.commands[:n], stopped.commands)
    assert kept.success  # the ramp holds its peak: still packed after 100 commands
    let_go = virtual_rollout(ReleasingPolicy(side=0, peak=0.12, ramp_queries=n // 8), spec, env, execute_steps=8,
                             max_steps=60, stop_on_success=False)
    assert let_go.steps_to_success == n and not let_go.success  # reached, then undone by the release
    assert not np.any(let_go.commands[n:])


class ShiftingPolicy(RampPolicy):
    """Each query's chunk differs from the one before (a constant offset per query), so blending shows."""

    def predict(self, *args, **kwargs):
        out = super().predict(*args, **kwargs)
        out.commands = out.commands + 0.01 * (len(self.queries) % 3)
        self.chunks.append(np.array(out.commands, np.float64))
        return out

    def __init__(self, side: int, peak: float):
        super().__init__(side, peak)
        self.chunks: list[np.ndarray] = []


def test_temporal_ensemble_executes_the_weighted_mean_of_the_chunks_that_predict_each_step(env):
    spec = next(s for s in sample_conditions(Task.PACKING, "test", n=6) if s.direction.value == "left")
    policy = ShiftingPolicy(side=0, peak=0.12)
    res = virtual_rollout(policy, spec, env, execute_steps=2, max_steps=12, stop_on_success=False, ensemble=0.3)
    assert res.queries == 6 and len(policy.chunks) == 6
    for step, executed in enumerate(res.commands):
        rows = [c[step - 2 * q] for q, c in enumerate(policy.chunks) if 0 <= step - 2 * q < len(c)]
        w = np.exp(-0.3 * np.arange(len(rows)))
        want = np.clip((w[:, None] * np.stack(rows)).sum(0) / w.sum(), env.command_low, env.command_high)
        np.testing.assert_allclose(executed, want, rtol=1e-6, atol=1e-7)
    plain = virtual_rollout(ShiftingPolicy(side=0, peak=0.12), spec, env, execute_steps=2, max_steps=12,
                            stop_on_success=False)
    assert not np.allclose(plain.commands, res.commands)  # without it, the newest chunk alone


def test_judge_every_stops_where_the_papers_chunk_ends_would_whatever_k(env):
    spec = next(s for s in sample_conditions(Task.PACKING, "test", n=6) if s.direction.value == "left")
    by_chunk = virtual_rollout(RampPolicy(side=0, peak=0.12), spec, env, execute_steps=8, max_steps=100)
    every_step = virtual_rollout(RampPolicy(side=0, peak=0.12), spec, env, execute_steps=1, max_steps=100)
    judged_8 = virtual_rollout(RampPolicy(side=0, peak=0.12), spec, env, execute_steps=1, max_steps=100,
                               judge_every=8)
    assert by_chunk.success and every_step.success and judged_8.success
    assert judged_8.steps_to_success % 8 == 0 and len(judged_8.commands) == judged_8.steps_to_success
    assert every_step.steps_to_success < judged_8.steps_to_success  # judged each step, it stops sooner
    with pytest.raises(ValueError, match="judge_every"):
        virtual_rollout(RampPolicy(0, 0.1), spec, env, judge_every=0)
