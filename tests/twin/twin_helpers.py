"""Shared by the tests that run the twin rig (a plain module, not a conftest).

``running_rig`` runs it in the test process (tests of the rig itself reach into its parts);
``rig_process`` runs it in a process of its own at raised priority, as a dataflow runs the twin
node, for the deployment tests whose timing limits (heartbeat 0.5 s, watchdog 0.3 s) must not
depend on the test process's GIL or on other work on the machine.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import threading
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


def _rig_main(conn, task: str, index: int, fps: float, placement_seed: int, nice: int, kw: dict) -> None:
    """The rig process: build the rig, answer the parent's calls until it says ``close``."""
    from swim_flow.node import _set_nice  # the runtime's own way to apply a node's nice (warns if not allowed)

    _set_nice(nice)
    try:
        with running_rig(task, index, fps, placement_seed, **kw) as rig:
            calls = {"status": lambda n: rig.device.status(n), "truth": lambda: rig.plant.truth(),
                     "close_stream": lambda: rig.stream.close()}
            conn.send(("ok", {"endpoint": rig.endpoint, "camera_url": rig.camera_url,
                              "experimenter_url": rig.experimenter_url}))
            while True:
                try:
                    name, args = conn.recv()
                except EOFError:  # the parent went away
                    break
                if name == "close":
                    break
                try:
                    conn.send(("ok", calls[name](*args)))
                except Exception as exc:  # noqa: BLE001 - the parent re-raises it
                    conn.send(("error", repr(exc)))
    except BaseException as exc:  # the parent shows why the rig did not come up (or went down)
        conn.send(("error", repr(exc)))


class _Part:
    """``rig.device.status(n)``, ``rig.plant.truth()``, ``rig.stream.close()`` over the pipe."""

    def __init__(self, proxy: "RigProxy", **methods: str) -> None:
        for attr, call in methods.items():
            setattr(self, attr, lambda *a, _c=call: proxy.call(_c, *a))


class RigProxy:
    """The parts of a rig in another process that the deployment tests watch."""

    def __init__(self, conn, info: dict) -> None:
        self._conn, self._lock = conn, threading.Lock()
        self.endpoint, self.camera_url = info["endpoint"], info["camera_url"]
        self.experimenter_url = info["experimenter_url"]
        self.urls = {"camera": self.camera_url, "can": self.endpoint}
        self.device = _Part(self, status="status")
        self.plant = _Part(self, truth="truth")
        self.stream = _Part(self, close="close_stream")

    def call(self, name: str, *args):
        with self._lock:
            self._conn.send((name, args))
            if not self._conn.poll(30.0):
                raise TimeoutError(f"the rig process did not answer {name!r} within 30 s")
            kind, value = self._conn.recv()
        if kind == "error":
            raise RuntimeError(f"rig process: {name}{args}: {value}")
        return value


@contextmanager
def rig_process(task: str, index: int, fps: float, placement_seed: int = 0, nice: int = -10,
                **kw) -> Iterator[RigProxy]:
    """``running_rig`` in a process of its own at ``nice`` (the twin node of a dataflow runs so)."""
    ctx = mp.get_context("spawn")  # a fresh interpreter: no GL context or zenoh session inherited
    parent, child = ctx.Pipe()
    proc = ctx.Process(target=_rig_main, args=(child, task, index, fps, placement_seed, nice, kw),
                       name="twin-rig", daemon=True)
    proc.start()
    try:
        if not parent.poll(120.0):
            raise TimeoutError("the rig process did not come up within 120 s")
        kind, value = parent.recv()
        if kind == "error":
            raise RuntimeError(f"the rig process failed to start: {value}")
        yield RigProxy(parent, value)
    finally:
        try:
            parent.send(("close", ()))
        except (BrokenPipeError, OSError):
            pass
        proc.join(30.0)
        if proc.is_alive():
            proc.kill()
            proc.join(5.0)
