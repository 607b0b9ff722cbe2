"""Policy node: one SWIM-VLA checkpoint answering chunk queries for either deployment.

Two ways to ask (both may be wired in one dataflow):

* ``request`` (Record ``{"id", "image", "tendons", "previous_tendons"?, "step"?, "previous_command"?, "instruction"?}``) -> ``reply`` (Record ``{"id",
  "commands", "anchors", "target", "compute_ms", "extra_ms"}``): the SWIM virtual world's queries.
* live: the newest ``image`` and ``tendons`` are kept; each ``trigger`` (e.g. the motor node's
  "chunk played" event) starts a query on them, and so does their first arrival when ``autostart``.
  The chunk goes out on ``chunk`` (Array (H, 2), kind ``command_chunk``; after ``max_queries`` the
  node finishes, which closes ``chunk``, so the motor node knows the last chunk has come).
  Checkpoints that read the episode clock get the commands played since the first chunk went out
  (``EpisodeClock``: elapsed control steps at the frame's stamp); checkpoints that read the last
  command get the motors' newest ``executed`` torques (zeros before the first): the robot holds
  them while the policy thinks, so they are the torques in effect at the query.

Every query also publishes the view it saw, its VSP anchors (diagnostics checkpoints), where it
located the named target (checkpoints with a locator) and
``latency`` = [compute, emulated extra, total, image age] in ms.
"""

from __future__ import annotations

from dataclasses import dataclass

from swim_flow import NodeSpec, Port, param
from swim_flow.messages import Array, Image, Points2D, Record, Text


@dataclass
class Params:
    checkpoint: str = param("checkpoints/swim_vla", "policy checkpoint directory (swim-flow train output)")
    instruction: str = param("", "instruction for live queries (requests may carry their own)")
    extra_latency_ms: float = param(0.0, "added to every query to emulate a larger model (paper's 7B: ~700)",
                                    ge=0, le=60000)
    calibration: str = param("", "camera calibration YAML: live frames are rectified to the policy's view")
    autostart: bool = param(True, "query as soon as the first live image and tendon lengths are there")
    max_queries: int = param(0, "live mode: finish after this many queries (0 = never)", ge=0)
    seed: int = param(0, "diffusion seed of the first query (query k uses seed + k)")
    threads: int = param(0, "torch CPU threads (0 = torch's default)", ge=0, le=64)


SPEC = NodeSpec(
    description="Serves a SWIM-VLA checkpoint: requests -> replies, or live frames + triggers -> chunks.",
    params=Params,
    inputs={
        "request": Port("query from the virtual world", (Record,)),
        "image": Port("live camera frame", (Image,)),
        "tendons": Port("live tendon lengths [m]", (Array,)),
        "trigger": Port("start a live query on the newest frame"),
        "executed": Port("torques the motors sent last tick [N m] (previous_command checkpoints)", (Array,)),
    },
    outputs={
        "reply": Port("answer to a request", (Record,)),
        "chunk": Port("live command chunk (H x 2, N m)", (Array,)),
        "view": Port("the frame as the policy saw it", (Image,)),
        "anchors": Port("VSP anchors over that view (pixels of the view)", (Points2D,)),
        "target": Port("where the policy located the named target (pixels of the view)", (Points2D,)),
        "latency": Port("compute, extra, total, image age [ms]", (Array,)),
        "ready": Port("the checkpoint is loaded (planners wait for it before timing themselves)", (Text,)),
    },
)


def run(node, params: Params) -> None:
    import time

    import numpy as np

    from swim_deploy.policy_server import EpisodeClock, LastCommand, PolicyServer, TendonHistory, answer_points

    prepare = None
    if params.calibration:
        from swim_deploy.rectify import PolicyView
        from swim_hardware.calibration import Calibration

        prepare = PolicyView(Calibration.load(params.calibration))
    server = PolicyServer(params.checkpoint, params.extra_latency_ms, params.seed, prepare, params.threads)
    node.logger.info("loaded %s (%s), extra latency %.0f ms", params.checkpoint, server.policy.meta.get("method"),
                     params.extra_latency_ms)
    live = {"image", "tendons"} <= node.wired_inputs
    if live and server.policy.reads_previous_command and "executed" not in node.wired_inputs:
        raise ValueError(f"{params.checkpoint} reads the last command sent (previous_command): for live queries "
                         "wire the policy node's `executed` input to the motors' `executed` output")
    node.send_output("ready", Text(f"loaded {params.checkpoint}"))

    def publish(ans, stamp_ns: int | None) -> None:
        node.send_output("view", Image(np.ascontiguousarray(ans.view)))
        h, w = ans.view.shape[:2]  # in the view's pixels, so a viewer draws them over the view
        for name, points in answer_points(ans.anchors, ans.target, w, h).items():
            node.send_output(name, points)
        age = (time.time_ns() - stamp_ns) / 1e6 - ans.total_ms if stamp_ns else float("nan")
        node.send_output("latency", Array(np.array([ans.compute_ms, ans.extra_ms, ans.total_ms, age]),
                                          names=["compute", "extra", "total", "image_age"], units="ms"))

    image = None
    tendons = TendonHistory()  # the newest lengths, and those one step before (tendon_velocity checkpoints)
    image_stamp = None
    clock = EpisodeClock()  # commands played since the first live chunk (episode_clock checkpoints)
    last = LastCommand()  # the motors' newest executed torques (previous_command checkpoints)
    live_queries = 0
    pending, trigger_ns = params.autostart, None
    for event in node:
        if event.type != "INPUT":
            if event.type == "UPSTREAM_FAILED":
                node.logger.error("upstream %s failed: %s", event.upstream, event.value)
            continue
        if event.id == "request":
            req = event.value.data
            try:
                prev = req.get("previous_tendons")
                ans = server.query(np.asarray(req["image"]), req.get("instruction") or params.instruction,
                                   np.asarray(req["tendons"]), None if prev is None else np.asarray(prev),
                                   req.get("step"), req.get("previous_command"))
            except (KeyError, ValueError) as exc:  # a bad request is the requester's bug: say which
                node.logger.error("bad request %s: %s", req.get("id"), exc)
                node.send_output("reply", Record({"id": req.get("id"), "error": str(exc)}, schema="policy_reply"))
                continue
            node.send_output("reply", Record({"id": req.get("id"), "commands": ans.commands, "anchors": ans.anchors,
                                              "target": ans.target, "compute_ms": ans.compute_ms, "extra_ms": ans.extra_ms},
                                             schema="policy_reply"))
            publish(ans, None)
            continue
        if event.id == "image":
            image, image_stamp = event.value.data, event.header.stamp_ns
        elif event.id == "tendons":
            tendons.add(event.header.stamp_ns, event.value.data)
        elif event.id == "executed":
            last.add(event.header.stamp_ns, event.value.data)
        elif event.id == "trigger":
            pending, trigger_ns = True, event.header.stamp_ns
        if (pending and image is not None and tendons.newest is not None
                and (not server.policy.reads_previous_command or last.current_at(trigger_ns))):
            pending = False
            step = clock.steps_at(image_stamp)
            ans = server.query(image, params.instruction, tendons.newest, tendons.previous(), step, last.value)
            live_queries += 1
            if server.policy.reads_episode_clock:
                node.logger.info("live query %d at episode step %d", live_queries, step)
            if server.policy.reads_previous_command:
                node.logger.info("live query %d after command %.6f %.6f", live_queries, *last.value)
            node.send_output("chunk", Array(ans.commands, names=["left", "right"], units="N m", kind="command_chunk"))
            clock.started(time.time_ns())
            publish(ans, image_stamp)
            if params.max_queries and live_queries >= params.max_queries:
                node.logger.info("sent %d chunks, finishing", live_queries)
                return
