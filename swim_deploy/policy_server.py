"""One policy checkpoint serving queries for both deployments, with its latency measured.

Direct deployment queries it on live camera frames (prepared to the policy's 256x256 view) and
encoder tendon lengths; SWIM's virtual world queries it on rendered frames. ``extra_latency_ms``
emulates a larger model's inference time (the paper's 7B model: about 700 ms per query): it is
added after the real forward pass, and every answer reports the latency that was really in force.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np


#: labels of the points a query publishes: the VSP anchors (arc-length fractions), the target estimate
ANCHOR_LABELS = ["1/4", "1/2", "3/4", "tip"]
TARGET_LABEL = "target?"  # the policy's own estimate, not the truth


def answer_points(anchors: Any, target: Any, width: int, height: int) -> dict[str, Any]:
    """The anchors and target estimate of one answer as ``Points2D`` in the pixels of the view it saw
    (``{"anchors": ..., "target": ...}``, each only where the checkpoint predicts it)."""
    from swim_flow.messages import Points2D

    out = {}
    if anchors is not None:
        out["anchors"] = Points2D(np.asarray(anchors) * [width, height], frame="pixels", labels=ANCHOR_LABELS)
    if target is not None:
        out["target"] = Points2D(np.asarray(target).reshape(1, 2) * [width, height], frame="pixels",
                                 labels=[TARGET_LABEL])
    return out


@dataclass
class Answer:
    """A command chunk, its VSP anchors (diagnostics checkpoints only), where it located the target
    (checkpoints with a locator) and how long it took."""

    commands: np.ndarray  # (H, 2) N m
    anchors: np.ndarray | None  # (4, 2) normalised coordinates of the view the policy saw
    view: np.ndarray  # (256, 256, 3) the frame as the policy saw it
    compute_ms: float
    extra_ms: float
    target: np.ndarray | None = None  # (2,) normalised (u, v) in the view the policy saw

    @property
    def total_ms(self) -> float:
        return self.compute_ms + self.extra_ms


class PolicyServer:
    """``Policy.load`` plus frame preparation, seeding and latency emulation."""

    def __init__(self, checkpoint: str | Path, extra_latency_ms: float = 0.0, seed: int = 0,
                 prepare: Callable[[np.ndarray], np.ndarray] | None = None, threads: int = 0) -> None:
        import torch

        from swim_vla.policy import Policy

        if threads > 0:
            torch.set_num_threads(threads)
        if extra_latency_ms < 0:
            raise ValueError(f"extra_latency_ms must be >= 0, got {extra_latency_ms}")
        self.policy = Policy.load(checkpoint)
        self.extra_latency_ms = float(extra_latency_ms)
        self.seed = int(seed)
        self.prepare = prepare
        self.queries = 0
        self.shape = tuple(self.policy.cfg.image_shape)

    def query(self, image: np.ndarray, instruction: str, tendon_lengths: np.ndarray,
              previous_tendon_lengths: np.ndarray | None = None, step: int | None = None,
              previous_command: np.ndarray | None = None) -> Answer:
        """Answer one query; raises ``swim_vla.policy.PolicyInputError`` naming a bad input.
        ``previous_tendon_lengths``: one 0.1 s step earlier (read by tendon_velocity checkpoints);
        ``step``: commands executed since the episode began (read by episode_clock checkpoints);
        ``previous_command``: the last torques sent (read by previous_command checkpoints)."""
        t0 = time.perf_counter()
        view = image
        if self.prepare is not None and tuple(image.shape) != self.shape:
            view = self.prepare(image)
        prev = None if previous_tendon_lengths is None else np.asarray(previous_tendon_lengths, dtype=np.float32)
        out = self.policy.predict(view, instruction, np.asarray(tendon_lengths, dtype=np.float32),
                                  seed=self.seed + self.queries, previous_tendon_lengths=prev, step=step,
                                  previous_command=previous_command)
        self.queries += 1
        compute = (time.perf_counter() - t0) * 1000
        t1 = time.perf_counter()
        if self.extra_latency_ms > 0:
            time.sleep(self.extra_latency_ms / 1000)
        extra = (time.perf_counter() - t1) * 1000
        return Answer(np.asarray(out.commands, np.float32), None if out.anchors is None else np.asarray(out.anchors),
                      view, compute, extra, None if out.target is None else np.asarray(out.target))


#: The policy's control step: ``previous_tendon_lengths`` means the lengths this long before.
CONTROL_STEP_S = 0.1


class EpisodeClock:
    """Commands executed since the first live chunk went out, from the robot's 10 Hz control
    clock (``episode_clock`` checkpoints): the motors play one command per CONTROL_STEP_S from
    the first chunk on, so elapsed time is the count, whatever the query latency."""

    def __init__(self) -> None:
        self.start_ns: int | None = None

    def started(self, stamp_ns: int) -> None:
        """The first chunk went out at ``stamp_ns`` (later calls change nothing)."""
        if self.start_ns is None:
            self.start_ns = int(stamp_ns)

    def steps_at(self, stamp_ns: int | None) -> int:
        """Commands executed by ``stamp_ns`` (0 before the first chunk, or without a stamp then)."""
        if self.start_ns is None or stamp_ns is None:
            return 0
        return max(0, int(round((int(stamp_ns) - self.start_ns) / 1e9 / CONTROL_STEP_S)))


class LastCommand:
    """The torques the motors sent last (``previous_command`` checkpoints), from their ``executed``
    messages: zeros before the first. The motors hold the last row of a chunk until the next one
    arrives, so at a query it is the torque in effect, as the virtual rollout's last executed
    command is. A query triggered by the tick that played a chunk's last row waits for that tick's
    ``executed`` (the two travel on different topics, so their order on arrival is not guaranteed)."""

    def __init__(self, action_dim: int = 2) -> None:
        self.value = np.zeros(action_dim, np.float32)
        self.stamp_ns: int | None = None

    def add(self, stamp_ns: int, torques) -> None:
        self.value, self.stamp_ns = np.asarray(torques, np.float32), int(stamp_ns)

    def current_at(self, trigger_ns: int | None) -> bool:
        """Whether the newest torques are those of the tick stamped ``trigger_ns`` or later (within half a
        control step); True without a trigger stamp (a query on the first frames)."""
        if trigger_ns is None:
            return True
        return self.stamp_ns is not None and self.stamp_ns >= int(trigger_ns) - int(CONTROL_STEP_S * 1e9 / 2)


class TendonHistory:
    """The live tendon readings a query needs: the newest, and the lengths one control step
    before it, interpolated from the two newest readings so that any reading rate works (the
    motors publish at their tick; a real rig's encoders may differ)."""

    def __init__(self) -> None:
        self._readings: list[tuple[int, np.ndarray]] = []  # (stamp_ns, lengths), newest last

    def add(self, stamp_ns: int, lengths) -> None:
        self._readings = (self._readings + [(int(stamp_ns), np.asarray(lengths, np.float64))])[-2:]

    @property
    def newest(self) -> np.ndarray | None:
        return self._readings[-1][1] if self._readings else None

    def previous(self) -> np.ndarray | None:
        """Lengths one control step before the newest (None until two readings are in)."""
        if len(self._readings) < 2:
            return None
        (t0, a), (t1, b) = self._readings
        dt = (t1 - t0) / 1e9
        if dt <= 0:
            return None
        return b - (b - a) * (CONTROL_STEP_S / dt)
