"""twin: the physical twin rig as a dataflow node (a stand-in for the real SpiRob rig).

Serves its camera as an MJPEG stream on 127.0.0.1:``camera_port`` and its two motor controllers
(ODrive CANSimple) on a CAN bus, runs its plant against the wall clock, and offers the
experimenter channel on 127.0.0.1:``experimenter_port`` (docs/twin.md). Its outputs are for the
recording only — the referee's verdict and the true body shape — and no deployment node may take
them as input (tests/twin/test_deployment_isolation.py checks every dataflow).
"""

from __future__ import annotations

from dataclasses import dataclass

from swim_flow import NodeSpec, Port, param
from swim_flow.messages import Points2D, Record


@dataclass
class Params:
    config: str = param("", "twin config YAML (default: the frozen configs/twin/spirob_twin.yaml)")
    scene: str = param("", "scene spec file of the first trial (default: task/split/index below)")
    task: str = param("grasping", "first trial's task", choices=("packing", "reaching", "grasping"))
    split: str = param("test", "first trial's split", choices=("train", "test"))
    index: int = param(0, "first trial's condition index in that split", ge=0)
    placement_seed: int = param(0, "seed of the hand-placement error of the first trial")
    can_interface: str = param("swim_zenoh", "python-can interface of the motor controllers' bus")
    can_channel: str = param("twin", "CAN channel")
    can_endpoint: str = param("", "swim_zenoh endpoint; empty = this run's hub")
    can_listen: bool = param(False, "the twin's bus listens on can_endpoint (standalone twin)")
    node_ids: list[int] = param(default_factory=lambda: [0, 1], help="ODrive node ids: left, right tendon")
    watchdog_timeout: float = param(0.3, "ODrive watchdog timeout, s", ge=0.01)
    camera_port: int = param(18554, "MJPEG stream port on 127.0.0.1 (0 = a free one)", ge=0, le=65535)
    experimenter_port: int = param(18555, "experimenter channel port on 127.0.0.1 (0 = a free one)", ge=0, le=65535)
    fps: float = param(0.0, "camera frame rate (0 = the config's)", ge=0, le=120)
    seed: int = param(0, "sensor-noise seed")


SPEC = NodeSpec(
    description="The physical twin: a wall-clock MuJoCo SpiRob behind an MJPEG camera and ODrive CAN controllers.",
    params=Params,
    inputs={"tick": Port("publishing rate of truth/status (e.g. timer/hz/10)", timer=True)},
    outputs={
        "referee": Port("the referee's verdict at the end of the run (recording only)", (Record,)),
        "truth": Port("true backbone, m, laid out as the camera shows the table: (-y, -x) (recording only)",
                      (Points2D,)),
        "status": Port("plant, camera and CAN statistics (~1 Hz)", (Record,)),
    },
)


def _first_scene(params: Params):
    from spirob.sampling import get_condition
    from spirob.scene import SceneSpec

    if params.scene:
        return SceneSpec.load(params.scene)
    return get_condition(params.task, params.split, params.index)


def run(node, params: Params) -> None:
    import time

    import can
    import numpy as np

    from swim_hardware.can_zenoh import resolve_endpoint
    from swim_twin.config import DEFAULT_PATH, load
    from swim_twin.rig import TwinRig

    cfg = load(params.config or DEFAULT_PATH)
    kw = {"interface": params.can_interface, "channel": params.can_channel}
    if params.can_interface == "swim_zenoh":
        kw.update(endpoint=resolve_endpoint(params.can_endpoint, node.zenoh_endpoints), listen=params.can_listen)
    bus = can.Bus(**kw)
    rig = TwinRig(cfg, bus, tuple(params.node_ids), params.camera_port, params.experimenter_port,
                  params.fps or None, params.watchdog_timeout, params.seed)
    try:
        placed = rig.start(_first_scene(params), params.placement_seed)
        node.logger.info("twin up (config %s, sha256 %s): camera %s, experimenter %s, CAN %s; trial %s",
                         cfg.path, cfg.sha256[:12], rig.camera_url, rig.experimenter_url, params.can_channel,
                         placed.condition_id or placed.task.value)
        last_status = 0.0
        for event in node:
            if rig.camera_error is not None:
                raise RuntimeError(f"twin camera failed: {rig.camera_error!r}")
            if event.type == "INPUT" and event.id == "tick":
                truth = rig.plant.truth()
                bb = truth["backbone"]
                node.send_output("truth", Points2D(np.column_stack([-bb[:, 1], -bb[:, 0]]), frame="world"),
                                 sim_time=truth["time"])
                if time.monotonic() - last_status >= 1.0:
                    last_status = time.monotonic()
                    node.send_output("status", Record(rig.stats(), schema="twin_status"))
        verdict = rig.verdict()
        node.send_output("referee", Record(verdict, schema="referee"))
        node.send_output("status", Record(rig.stats(), schema="twin_status"))
        s = rig.stats()["plant"]
        node.logger.info("referee: %s (%s); plant %.1f s simulated, %d overruns (%.3f s lost)",
                         "SUCCESS" if verdict["success"] else "FAILURE", verdict["reason"], s["sim_s"],
                         s["overruns"], s["lost_s"])
    finally:
        rig.close()
        bus.shutdown()
