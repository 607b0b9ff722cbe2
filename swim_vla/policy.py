"""Inference API: ``Policy.load(dir).predict(image, instruction, tendon_lengths)``.

Inputs are validated (clear errors naming the argument), commands come back in physical units
(motor torques, un-normalised with the checkpoint's q01/q99 bounds) and are never NaN.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Optional, Sequence

import numpy as np
import torch

from .checkpoint import KINDS, load_model
from .modeling_swim_vla import InstructionError
from .normalization import proprio_input


class PolicyInputError(ValueError):
    """An input to ``predict`` has the wrong type, shape, dtype or value."""


@dataclass
class PolicyOutput:
    commands: np.ndarray  # (H, 2) or (B, H, 2) float32, physical units
    anchors: Optional[np.ndarray] = None  # (4, 2) or (B, 4, 2) normalised image coords; None without VSP head
    target: Optional[np.ndarray] = None  # (2,) or (B, 2) where the policy locates the named target (u, v normalised)


class Policy:
    """A loaded SWIM-VLA checkpoint ready for single or batched queries."""

    def __init__(self, model, normalizers, meta: dict[str, Any], device: str | torch.device = "cpu",
                 default_seed: int = 0) -> None:
        self.model = model.to(device).eval()
        self.cfg = model.cfg
        self.normalizers = normalizers
        self.meta = meta
        self.device = torch.device(device)
        self.default_seed = default_seed

    @classmethod
    def load(cls, ckpt_dir: str | Path, device: str | torch.device = "cpu", kinds: tuple[str, ...] = KINDS,
             default_seed: int = 0) -> "Policy":
        model, normalizers, meta = load_model(ckpt_dir, kinds)
        return cls(model, normalizers, meta, device, default_seed)

    @property
    def horizon(self) -> int:
        return self.cfg.horizon

    @property
    def has_anchors(self) -> bool:
        return self.model.vsp is not None

    @property
    def can_locate(self) -> bool:
        """True when the checkpoint carries a target locator or (diagnostics) a grounding head."""
        return self.model.locator is not None or self.model.grounding is not None

    # ------------------------------------------------------------------ validation
    def _check(self, image: Any, instruction: Any, tendons: Any) -> tuple[np.ndarray, list[str], np.ndarray, bool]:
        if torch.is_tensor(image):
            image = image.detach().cpu().numpy()
        if not isinstance(image, np.ndarray):
            raise PolicyInputError(f"image must be a numpy uint8 array, got {type(image).__name__}")
        shp = tuple(self.cfg.image_shape)
        if image.dtype != np.uint8:
            raise PolicyInputError(f"image dtype must be uint8, got {image.dtype}")
        if image.shape == shp:
            batched = False
            image = image[None]
        elif image.ndim == 4 and image.shape[1:] == shp:
            batched = True
        else:
            raise PolicyInputError(f"image shape must be {shp} or (B, {', '.join(map(str, shp))}), got {image.shape}")
        B = image.shape[0]
        if B == 0:
            raise PolicyInputError("image batch is empty")
        if isinstance(instruction, str):
            instr = [instruction] * B
        elif isinstance(instruction, Sequence) and batched:
            instr = list(instruction)
            if len(instr) != B:
                raise PolicyInputError(f"got {len(instr)} instructions for {B} images")
        else:
            raise PolicyInputError(f"instruction must be a str (or a list of B str when batched), got {type(instruction).__name__}")
        for i, s in enumerate(instr):
            try:
                self.model.text.ids(s)
            except InstructionError as e:
                raise PolicyInputError(f"instruction[{i}]: {e}" if batched else f"instruction: {e}") from None
        ten = self._vector(tendons, "tendon_lengths", self.cfg.proprio_dim, B, batched)
        return image, instr, ten, batched

    @staticmethod
    def _vector(value: Any, name: str, width: int, B: int, batched: bool) -> np.ndarray:
        """One checked float vector per observation (tendon lengths, a command) -> (B, width)."""
        v = np.asarray(value, dtype=np.float32)
        want = (B, width) if batched else (width,)
        if v.shape != want:
            raise PolicyInputError(f"{name} shape must be {want}, got {v.shape}")
        if not np.isfinite(v).all():
            raise PolicyInputError(f"{name} contains NaN/Inf: {v.tolist()}")
        return v.reshape(B, -1)

    def _tensors(self, image: np.ndarray, ten: np.ndarray, previous: Optional[np.ndarray] = None,
                 step: Any = None, previous_command: Any = None, batched: bool = False
                 ) -> tuple[torch.Tensor, torch.Tensor]:
        """Checked inputs -> (uint8 image tensor, the proprio token's input) on the policy's device."""
        img_t = torch.from_numpy(np.require(image, requirements=["C", "W"])).to(self.device)
        steps = self._steps(step, image.shape[0]) if self.cfg.episode_clock else None
        last = None
        if self.cfg.previous_command:
            if previous_command is None:
                raise PolicyInputError("this checkpoint reads the last command sent (previous_command): pass "
                                       "previous_command, zeros before the first command")
            last = self._vector(previous_command, "previous_command", self.cfg.action_dim, image.shape[0], batched)
        ten_n = proprio_input(self.normalizers, np.array(ten), previous, self.cfg.tendon_velocity,
                              steps, last).to(self.device)
        return img_t, ten_n

    def _steps(self, step: Any, B: int) -> np.ndarray:
        """The episode clock's input, checked: one count >= 0 of executed commands per observation."""
        if step is None:
            raise PolicyInputError("this checkpoint reads the episode clock (episode_clock): pass step, "
                                   "the number of commands executed since the episode began")
        s = np.asarray(step)
        if s.ndim == 0:
            s = np.full(B, s)
        if s.shape != (B,) or not np.issubdtype(s.dtype, np.number) or not np.isfinite(s).all() or (s < 0).any():
            raise PolicyInputError(f"step must be a count >= 0 of executed commands (one per observation), got {step!r}")
        return s.astype(np.float32)

    @property
    def reads_episode_clock(self) -> bool:
        """Whether the checkpoint reads the episode clock (``step`` in ``predict``)."""
        return bool(self.cfg.episode_clock)

    @property
    def reads_previous_command(self) -> bool:
        """Whether the checkpoint reads the last command sent (``previous_command`` in ``predict``)."""
        return bool(self.cfg.previous_command)

    @property
    def reads_tendon_change(self) -> bool:
        """Whether the checkpoint reads the tendons' change over the last step (``previous_tendon_lengths``)."""
        return bool(self.cfg.tendon_velocity)

    # ------------------------------------------------------------------ predict
    @torch.no_grad()
    def predict(self, image: Any, instruction: str | Sequence[str], tendon_lengths: Any, seed: Optional[int] = None,
                return_anchors: bool = True, previous_tendon_lengths: Any = None, step: Any = None,
                previous_command: Any = None) -> PolicyOutput:
        """Predict an H-step command chunk (with ``return_anchors``, also the VSP anchors and the
        located target where the checkpoint has them). ``seed=None`` uses the policy's default seed, so a
        query is reproducible; pass different seeds to draw different diffusion samples.
        ``previous_tendon_lengths``: the lengths one 0.1 s step before ``tendon_lengths``, read by
        ``tendon_velocity`` checkpoints (None: the body is at rest); others ignore it. ``step``: the
        commands executed since the episode began, read (and required) by ``episode_clock`` checkpoints.
        ``previous_command``: the command sent just before the frame (zeros before the first), read
        (and required) by ``previous_command`` checkpoints."""
        image, instr, ten, batched = self._check(image, instruction, tendon_lengths)
        prev = None
        if previous_tendon_lengths is not None:
            prev = self._vector(previous_tendon_lengths, "previous_tendon_lengths", self.cfg.proprio_dim,
                                image.shape[0], batched)
        g = torch.Generator().manual_seed(self.default_seed if seed is None else int(seed))
        img_t, ten_n = self._tensors(image, ten, prev, step, previous_command, batched)
        a_n, anchors, target = self.model.predict_normalized(img_t, instr, ten_n, g, with_anchors=return_anchors)
        cmds = self.normalizers["commands"].unnormalize(a_n.cpu()).numpy().astype(np.float32)
        if not np.isfinite(cmds).all():
            raise FloatingPointError("policy produced non-finite commands; the checkpoint weights are corrupt")
        anc = anchors.cpu().numpy().astype(np.float32) if anchors is not None else None
        tgt = target.cpu().numpy().astype(np.float32) if target is not None else None
        if not batched:
            cmds = cmds[0]
            anc = anc[0] if anc is not None else None
            tgt = tgt[0] if tgt is not None else None
        return PolicyOutput(commands=cmds, anchors=anc, target=tgt)

    @torch.no_grad()
    def locate(self, image: Any, instruction: str, tendon_lengths: Any, step: int = 0) -> Optional[np.ndarray]:
        """Where the policy thinks the named target is: (u, v) in normalised image coordinates, from
        the locator's keypoint 0 or the grounding head; None when the checkpoint has neither.
        ``step``: the episode clock, for checkpoints that read it (default: the episode's start; the
        last command, for checkpoints that read it, is then none)."""
        if not self.can_locate:
            return None
        image, instr, ten, batched = self._check(image, instruction, tendon_lengths)
        if batched:
            raise PolicyInputError("locate takes one observation, not a batch")
        img_t, ten_n = self._tensors(image, ten, step=step, previous_command=np.zeros(self.cfg.action_dim))
        h, _, kp = self.model.encode_all(img_t, instr, ten_n)
        return self.model.located_target(h, kp)[0].cpu().numpy()
