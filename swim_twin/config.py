"""The twin's differences from the nominal world: literature ranges, one frozen draw, validation.

``configs/twin/spirob_twin.yaml`` holds, for every perturbed quantity, the published range it may
take, the source of that range, and the value this twin was given: one draw from the range with
the file's seed, made once with ``python -m swim_twin.config draw`` and frozen before the first
deployment trial. Loading refuses a value outside its published range and any unknown key, so the
twin cannot quietly drift towards a deployment's score; ``FROZEN_SHA256`` pins the file's content
(tests/twin/test_twin_config.py) and changing it is a visible, reviewed act.
"""

from __future__ import annotations

import hashlib
import math
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from swim_flow.errors import UserError

#: sha256 of configs/twin/spirob_twin.yaml as frozen on 2026-12-15, before any deployment trial.
FROZEN_SHA256 = "2b91dfaf2343466873865c59f03ec217102c53c4b16d6c2dc59187230006d656"
DEFAULT_PATH = Path(__file__).resolve().parent.parent / "configs" / "twin" / "spirob_twin.yaml"
N_JOINTS = 24
CONFIG_VERSION = 1


class TwinConfigError(UserError, ValueError):
    """A twin config that cannot be used; the message names the file and the key."""


@dataclass(frozen=True)
class Ranged:
    """One perturbed quantity: its frozen value(s), the published range and where it comes from."""

    value: tuple[float, ...]
    low: float
    high: float
    distribution: str  # uniform | loguniform | fixed
    source: str

    count: int = 1  # how many values (1 = a scalar in the file)

    @property
    def scalar(self) -> float:
        return self.value[0]


#: name -> (count of values, distribution, default range) of every dynamics entry.
DYNAMICS_KEYS: dict[str, tuple[int, str]] = {
    "joint_stiffness_scale": (N_JOINTS, "uniform"),
    "joint_damping_scale": (N_JOINTS, "loguniform"),
    "tendon_friction_scale": (2, "uniform"),
    "tendon_slack_m": (2, "uniform"),
    "torque_constant_scale": (2, "uniform"),
    "actuator_lag_s": (2, "uniform"),
    "command_delay_s": (1, "fixed"),
    "command_jitter_s": (1, "fixed"),
    "contact_friction_scale": (1, "uniform"),
}
PLACEMENT_KEYS: dict[str, tuple[int, str]] = {
    "position_error_m": (1, "fixed"),
    "yaw_error_deg": (1, "fixed"),
}


@dataclass(frozen=True)
class TwinConfig:
    """Everything that makes the twin a different robot from the nominal world."""

    dynamics: dict[str, Ranged]
    placement: dict[str, Ranged]
    camera: dict[str, Ranged]  # TwinCameraSpec fields (swim_twin.camera)
    look: dict[str, Ranged]  # the room's light (RenderStyle overrides)
    encoder_counts_per_turn: int
    seed: int
    frozen: str
    path: str = ""
    sha256: str = ""

    def d(self, key: str) -> np.ndarray:
        """The frozen values of dynamics entry ``key`` as an array."""
        return np.asarray(self.dynamics[key].value, dtype=float)

    @staticmethod
    def plain(section: dict[str, Ranged]) -> dict[str, Any]:
        """``key -> value`` (a scalar for one value, else a list) of a free-form section."""
        return {k: (r.value[0] if r.count == 1 else list(r.value)) for k, r in section.items()}


def _err(path: str, key: str, msg: str) -> TwinConfigError:
    return TwinConfigError(f"{path}: {key}: {msg}")


def _ranged(raw: Any, path: str, key: str, count: int | None, dist: str) -> Ranged:
    if not isinstance(raw, Mapping):
        raise _err(path, key, f"expected a mapping with value/range/source, got {type(raw).__name__}")
    unknown = set(raw) - {"value", "range", "distribution", "source", "note"}
    if unknown:
        raise _err(path, key, f"unknown key(s) {sorted(unknown)} (allowed: value, range, distribution, source, note)")
    src = raw.get("source")
    if not isinstance(src, str) or len(src.strip()) < 10:
        raise _err(path, f"{key}.source", "every magnitude needs its published source")
    rng = raw.get("range")
    if (not isinstance(rng, (list, tuple)) or len(rng) != 2
            or not all(isinstance(v, (int, float)) and math.isfinite(v) for v in rng) or rng[0] > rng[1]):
        raise _err(path, f"{key}.range", f"expected [low, high] numbers with low <= high, got {rng!r}")
    value = raw.get("value")
    vals = value if isinstance(value, (list, tuple)) else [value]
    if ((count is not None and len(vals) != count) or not vals
            or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in vals)):
        raise _err(path, f"{key}.value", f"expected {count or 'one or more'} number(s), got {value!r}")
    distribution = raw.get("distribution", dist)
    if distribution not in ("uniform", "loguniform", "fixed"):
        raise _err(path, f"{key}.distribution", f"must be uniform, loguniform or fixed, got {distribution!r}")
    lo, hi = float(rng[0]), float(rng[1])
    for i, v in enumerate(vals):
        if not (math.isfinite(v) and lo - 1e-12 <= v <= hi + 1e-12):
            where = f"{key}.value[{i}]" if len(vals) > 1 else f"{key}.value"
            raise _err(path, where, f"{v} lies outside its published range [{lo}, {hi}]")
    return Ranged(tuple(float(v) for v in vals), lo, hi, distribution, src.strip(),
                  len(vals) if isinstance(value, (list, tuple)) else 1)


def _section(raw: Any, path: str, name: str, keys: dict[str, tuple[int, str]] | None) -> dict[str, Ranged]:
    """A section of ranged entries: exactly ``keys`` (name -> count, distribution), or any (None)."""
    if not isinstance(raw, Mapping):
        raise _err(path, name, "expected a mapping")
    if keys is None:
        return {str(k): _ranged(v, path, f"{name}.{k}", None, "fixed") for k, v in raw.items()}
    unknown = set(raw) - set(keys)
    if unknown:
        raise _err(path, name, f"unknown key(s) {sorted(unknown)} (allowed: {', '.join(keys)})")
    missing = set(keys) - set(raw)
    if missing:
        raise _err(path, name, f"missing key(s) {sorted(missing)}")
    return {k: _ranged(raw[k], path, f"{name}.{k}", n, dist) for k, (n, dist) in keys.items()}


def parse(data: Any, path: str = "<twin config>", sha256: str = "") -> TwinConfig:
    """Validate a loaded mapping; every error names ``path`` and the key."""
    if not isinstance(data, Mapping):
        raise TwinConfigError(f"{path}: expected a mapping at the top level")
    allowed = {"version", "seed", "frozen", "dynamics", "placement", "camera", "look", "encoder_counts_per_turn"}
    unknown = set(data) - allowed
    if unknown:
        raise TwinConfigError(f"{path}: unknown top-level key(s) {sorted(unknown)} (allowed: {', '.join(sorted(allowed))})")
    if data.get("version") != CONFIG_VERSION:
        raise _err(path, "version", f"expected {CONFIG_VERSION}, got {data.get('version')!r}")
    for k in ("seed", "encoder_counts_per_turn"):
        if not isinstance(data.get(k), int) or data[k] < 0:
            raise _err(path, k, f"expected a non-negative integer, got {data.get(k)!r}")
    if not isinstance(data.get("frozen"), str):
        raise _err(path, "frozen", "expected the date the values were frozen (YYYY-MM-DD)")
    return TwinConfig(
        dynamics=_section(data.get("dynamics"), path, "dynamics", DYNAMICS_KEYS),
        placement=_section(data.get("placement"), path, "placement", PLACEMENT_KEYS),
        camera=_section(data.get("camera"), path, "camera", None),
        look=_section(data.get("look"), path, "look", None),
        encoder_counts_per_turn=int(data["encoder_counts_per_turn"]),
        seed=int(data["seed"]), frozen=str(data["frozen"]), path=path, sha256=sha256,
    )


def load(path: str | Path = DEFAULT_PATH) -> TwinConfig:
    """Read and validate a twin config file."""
    from swim_flow import safe_yaml

    p = Path(path)
    if not p.is_file():
        raise TwinConfigError(f"{p}: twin config file not found")
    raw = p.read_bytes()
    try:
        data = safe_yaml.load(p)
    except safe_yaml.UserFileError as exc:
        raise TwinConfigError(f"not a readable twin config: {exc}") from None
    return parse(data, str(p), hashlib.sha256(raw).hexdigest())


def draw(ranges: Mapping[str, tuple[float, float, str, int]], seed: int) -> dict[str, list[float]]:
    """One draw of every entry from its range (``name -> (low, high, distribution, count)``)."""
    rng = np.random.default_rng(seed)
    out: dict[str, list[float]] = {}
    for name, (lo, hi, dist, count) in ranges.items():
        if dist == "fixed":
            vals = np.full(count, lo)
        elif dist == "loguniform":
            vals = np.exp(rng.uniform(math.log(lo), math.log(hi), count))
        else:
            vals = rng.uniform(lo, hi, count)
        out[name] = [round(float(v), 6) for v in vals]
    return out


def _main(argv: list[str]) -> int:
    """``python -m swim_twin.config draw [FILE]``: print a fresh draw of FILE's ranges (its seed).

    This is how the frozen values were made; ``check`` validates a file and prints its sha256.
    """
    if not argv or argv[0] not in ("draw", "check"):
        print("usage: python -m swim_twin.config draw|check [FILE]", file=sys.stderr)
        return 2
    path = Path(argv[1]) if len(argv) > 1 else DEFAULT_PATH
    if argv[0] == "check":
        cfg = load(path)
        print(f"{path}: ok, sha256 {cfg.sha256}, frozen {cfg.frozen}"
              + ("" if cfg.sha256 == FROZEN_SHA256 else " (NOT the frozen twin)"))
        return 0
    cfg = load(path)
    ranges = {f"{sec}.{k}": (r.low, r.high, r.distribution, len(r.value))
              for sec, entries in (("dynamics", cfg.dynamics), ("placement", cfg.placement))
              for k, r in entries.items()}
    ranges.update({f"camera.{k}": (r.low, r.high, r.distribution, len(r.value))
                   for k, r in cfg.camera.items() if r.distribution != "fixed"})
    for k, v in draw(ranges, cfg.seed).items():
        print(f"{k}: {v}")
    return 0


if __name__ == "__main__":
    raise SystemExit(_main(sys.argv[1:]))
