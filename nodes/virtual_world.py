"""Virtual-world node: SWIM's iterative virtual rollout against the policy node.

Takes the scene estimated from the first camera frame (``scene``: a SceneSpec record from the
segmenter), builds it in the nominal MuJoCo world with the predefined object models, and queries
the policy node (``request`` -> ``reply``) on rendered frames: K of each H-command chunk are
executed in simulation and appended to U, until the virtual task is complete or ``max_steps``.
Then the whole sequence U goes out on ``sequence`` (kind ``command_sequence``) and the node
finishes. The virtual world judges only its own simulated scene; it never sees the robot.

With ``tries`` > 1 a plan the virtual world judges a failure is made again with other diffusion
samples (``swim_deploy.virtual_rollout.plan_sequence``); the recording then holds the frames,
anchors and commands of the plan that is sent, and ``plan`` lists every try's verdict.
"""

from __future__ import annotations

from dataclasses import dataclass

from swim_flow import NodeSpec, Port, param
from swim_flow.messages import Array, Image, Points2D, Record


@dataclass
class Params:
    execute: int = param(8, "commands executed per query, K (of H = 15)", ge=1, le=15)
    max_steps: int = param(100, "longest sequence, in 0.1 s commands", ge=1, le=1000)
    stop_on_success: bool = param(True, "stop at virtual task completion (SWIM); False: always max_steps")
    reply_timeout_s: float = param(30.0, "how long to wait for one policy reply", ge=0.1)
    seed: int = param(0, "seed of the first query")
    tries: int = param(1, "virtual rollouts until one succeeds virtually (1: the paper's single plan)", ge=1, le=20)


SPEC = NodeSpec(
    description="Rebuilds the estimated scene in MuJoCo, rolls the policy out virtually, sends the sequence U.",
    params=Params,
    inputs={
        "scene": Port("estimated scene (SceneSpec record)", (Record,)),
        "reply": Port("policy node's answers", (Record,)),
        "policy_ready": Port("the policy node has loaded its checkpoint (planning is timed from then)"),
    },
    outputs={
        "request": Port("queries to the policy node", (Record,)),
        "frame": Port("rendered virtual scene after each command", (Image,)),
        "query_frame": Port("the frame each policy query saw (the VSP anchors belong over it)", (Image,)),
        "anchors": Port("VSP anchors predicted on the queried frame (its pixels)", (Points2D,)),
        "target": Port("where the policy located the named target on the queried frame (its pixels)", (Points2D,)),
        "executed": Port("each command executed in the virtual world", (Array,)),
        "sequence": Port("the complete command sequence U (T x 2, N m)", (Array,)),
        "plan": Port("what planning did: steps, queries, time, virtual verdict", (Record,)),
    },
)


class RemotePolicy:
    """The ChunkPolicy protocol over the dataflow: send a request, wait for its reply."""

    def __init__(self, node, timeout: float) -> None:
        self.node, self.timeout, self.n = node, timeout, 0
        self.stopped = False

    def predict(self, image, instruction, tendon_lengths, seed=None, previous_tendon_lengths=None, step=None,
                previous_command=None):
        import time

        self.n += 1
        self.node.send_output("request", Record({"id": self.n, "image": image, "tendons": tendon_lengths,
                                                 "previous_tendons": previous_tendon_lengths, "step": step,
                                                 "previous_command": previous_command,
                                                 "instruction": instruction, "seed": seed}, schema="policy_request"))
        deadline = time.monotonic() + self.timeout
        while True:
            ev = self.node.next(timeout=max(0.0, deadline - time.monotonic()))
            if ev is None:
                if self.node.stop_requested:
                    raise InterruptedError("run stopped while waiting for the policy")
                raise TimeoutError(f"no reply from the policy node to query {self.n} within {self.timeout:g} s")
            if ev.type == "STOP":
                raise InterruptedError("run stopped while waiting for the policy")
            if ev.type == "UPSTREAM_FAILED":
                raise RuntimeError(f"the policy node failed: {ev.value}")
            if ev.type == "INPUT" and ev.id == "reply" and ev.value.data.get("id") == self.n:
                data = ev.value.data
                if data.get("error"):
                    raise RuntimeError(f"the policy refused query {self.n}: {data['error']}")
                return _Answer(data["commands"], data.get("anchors"), data.get("target"))


@dataclass
class _Answer:
    commands: object
    anchors: object
    target: object = None


def run(node, params: Params) -> None:
    import time

    import numpy as np

    from spirob.env import SpiRobEnv
    from spirob.scene import SceneSpec
    from swim_deploy.policy_server import answer_points
    from swim_deploy.virtual_rollout import plan_sequence

    spec = None
    waits_for_policy = "policy_ready" in node.stats_in
    policy_ready = not waits_for_policy
    for event in node:
        if event.type == "INPUT" and event.id == "scene":
            spec = SceneSpec.from_dict(event.value.data)  # raises SceneSpecError naming the key
        elif event.type == "INPUT" and event.id == "policy_ready":
            policy_ready = True
        if spec is not None and policy_ready:
            break
    if spec is None or not policy_ready:
        node.logger.info("stopped before a scene and a ready policy were there")
        return
    env = SpiRobEnv(render=True)
    # what each try would record: streamed as it comes with one try; with more, held until the
    # plan to send is known (tries overlap in simulated time, the recording shows the sent one)
    held: list[list[tuple]] = []
    states: list[list[tuple]] = []  # per try: the frames between queries, rendered after U is sent

    def emit(port: str, value, sim_time: float) -> None:
        if params.tries == 1:
            node.send_output(port, value, sim_time=sim_time)
        else:
            held[-1].append((port, value, sim_time))

    def on_try(k: int, seed: int) -> None:
        held.append([])
        states.append([])
        if k:
            node.logger.info("virtual try %d of %d failed; trying again with seed %d", k, params.tries, seed)

    def on_query(obs, ans) -> None:
        emit("query_frame", Image(obs.image), obs.time)
        h, w = obs.image.shape[:2]  # in pixels of the frame the policy saw, to draw them over it
        for name, points in answer_points(ans.anchors, ans.target, w, h).items():
            emit(name, points, obs.time)

    def on_step(obs, command) -> None:
        emit("executed", Array(np.asarray(command), names=["left", "right"], units="N m"), obs.time)
        if obs.image is not None:
            emit("frame", Image(obs.image), obs.time)
        else:
            states[-1].append((obs.time, env.snapshot()))

    obs0 = env.reset(spec)
    node.send_output("frame", Image(obs0.image), sim_time=0.0)
    t0 = time.perf_counter()
    plan = plan_sequence(RemotePolicy(node, params.reply_timeout_s), spec, env, params.execute, params.max_steps,
                         params.tries, params.stop_on_success, params.seed, on_try=on_try, on_step=on_step,
                         on_query=on_query)
    plan_s = time.perf_counter() - t0
    res = plan.result
    U = np.asarray(res.commands, dtype=np.float32)
    node.send_output("sequence", Array(U, names=["left", "right"], units="N m", kind="command_sequence"))
    node.send_output("plan", Record({"steps": int(len(U)), "queries": plan.queries, "planning_s": plan_s,
                                     "policy_s": plan.policy_seconds, "execution_s": len(U) * 0.1,
                                     "virtual_success": bool(res.success), "virtual_reason": res.result.reason,
                                     "tries": len(plan.tries), "sent_try": plan.chosen,
                                     "try_reasons": [t.result.reason for t in plan.tries],
                                     "condition_id": spec.condition_id, "instruction": spec.instruction},
                                    schema="swim_plan"))
    node.logger.info("planned U: %d commands (%.1f s to execute) in %.2f s with %d queries over %d tr%s "
                     "(sent: try %d); virtual verdict: %s", len(U), len(U) * 0.1, plan_s, plan.queries,
                     len(plan.tries), "y" if len(plan.tries) == 1 else "ies", plan.chosen,
                     "success" if res.success else res.result.reason)
    if params.tries > 1:
        for port, value, sim_time in held[plan.chosen]:
            node.send_output(port, value, sim_time=sim_time)
    for sim_time, snap in states[plan.chosen]:  # while the robot plays U: the frames between queries
        if node.stop_requested:
            break
        env.restore(snap)
        node.send_output("frame", Image(env.render()), sim_time=sim_time)
    env.close()
