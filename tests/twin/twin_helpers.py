"""Shared by the tests that run the twin rig in the test process (a plain module, not a conftest)."""

from __future__ import annotations

import os
import time
from contextlib import contextmanager
from typing import Callable, Iterator


def wait_until(pred: Callable[[], bool], timeout: float, step: float = 0.005) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(step)
    return pred()


def node_pid(run_id: str, node_id: str) -> int | None:
    """Pid of a run's node process (its environment carries the run id and its node config)."""
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                env = open(f"/proc/{d}/environ", "rb").read()
            except OSError:
                continue
            if run_id.encode() in env and f'"node_id": "{node_id}"'.encode() in env:
                return int(d)
    return None


@contextmanager
def running_rig(task: str, index: int, fps: float, placement_seed: int = 0, **kw) -> Iterator:
    """A twin rig on a listening swim_zenoh bus; ``rig.endpoint`` and ``rig.urls`` say how to reach it."""
    from spirob.sampling import get_condition
    from swim_flow.transport import free_port
    from swim_hardware.can_zenoh import ZenohCanBus
    from swim_twin.config import load
    from swim_twin.rig import TwinRig

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    bus = ZenohCanBus(channel="twin", endpoint=endpoint, listen=True)
    rig = TwinRig(load(), bus, fps=fps, **kw)
    try:
        rig.start(get_condition(task, "test", index), placement_seed=placement_seed)
        rig.endpoint = endpoint
        rig.urls = {"camera": rig.camera_url, "can": endpoint}
        yield rig
    finally:
        rig.close()
        bus.shutdown()
