"""The twin plant: frozen config, wall-clock physics, delays, encoders, placement, referee."""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from spirob.env import SpiRobEnv
from spirob.sampling import get_condition
from swim_twin import config as C
from swim_twin.plant import TwinPlant


@pytest.fixture(scope="module")
def cfg():
    return C.load()


def test_config_is_the_frozen_twin(cfg):
    assert cfg.sha256 == C.FROZEN_SHA256, "configs/twin/spirob_twin.yaml changed after it was frozen"
    for section in (cfg.dynamics, cfg.placement, cfg.camera, cfg.look):
        for key, r in section.items():
            assert len(r.source) >= 10, key
            assert all(r.low - 1e-12 <= v <= r.high + 1e-12 for v in r.value), key


def _raw():
    return yaml.safe_load(C.DEFAULT_PATH.read_text())


def test_value_outside_its_published_range_is_refused():
    raw = _raw()
    raw["dynamics"]["contact_friction_scale"]["value"] = 1.6
    with pytest.raises(C.TwinConfigError, match=r"dynamics\.contact_friction_scale\.value: 1\.6 lies outside"):
        C.parse(raw, "x.yaml")


def test_unknown_key_missing_source_and_wrong_count_name_the_key():
    raw = _raw()
    raw["dynamics"]["joint_stiffnes_scale"] = raw["dynamics"].pop("joint_stiffness_scale")
    with pytest.raises(C.TwinConfigError, match=r"x\.yaml: dynamics: unknown key\(s\) \['joint_stiffnes_scale'\]"):
        C.parse(raw, "x.yaml")
    raw = _raw()
    raw["dynamics"]["tendon_slack_m"]["source"] = ""
    with pytest.raises(C.TwinConfigError, match=r"dynamics\.tendon_slack_m\.source"):
        C.parse(raw, "x.yaml")
    raw = _raw()
    raw["dynamics"]["joint_damping_scale"]["value"] = [1.0] * 23
    with pytest.raises(C.TwinConfigError, match=r"joint_damping_scale\.value: expected 24"):
        C.parse(raw, "x.yaml")


def test_missing_or_unreadable_file(tmp_path: Path):
    with pytest.raises(C.TwinConfigError, match="not found"):
        C.load(tmp_path / "nope.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_bytes(b"\xff\xfe\x00binary")
    with pytest.raises(C.TwinConfigError, match="bad.yaml"):
        C.load(bad)


def test_same_command_moves_the_twin_differently_from_the_nominal_world(cfg):
    spec = get_condition("reaching", "test", 0)
    plant = TwinPlant(cfg)
    plant.layout(spec, 0)
    nominal = SpiRobEnv(render=False)
    nominal.reset(spec)
    u = np.array([0.03, 0.0])
    for k in range(2):
        plant.set_motor_torque(k, float(u[k]))
    t = time.monotonic() + 1.0  # every command is due by now (delay is ~13 ms)
    for _ in range(15):  # 1.5 s in 0.1 s slices, like 15 commands
        plant.step(50, t)
        nominal.step(u)
    tip_twin, tip_nom = plant.truth()["backbone"][-1], nominal.backbone()[-1]
    gap = float(np.linalg.norm(tip_twin - tip_nom))
    assert 0.002 < gap < 0.06, gap  # a different robot, not a different task


def test_torque_waits_for_the_command_delay_then_lags(cfg):
    plant = TwinPlant(cfg)
    plant.layout(get_condition("packing", "test", 0), 0)
    t0 = time.monotonic()
    plant.set_motor_torque(0, 0.05)
    plant.step(1, t0)  # before the ~13 ms delay: nothing applied
    assert plant.truth()["applied_torque"][0] == 0.0
    plant.step(5, t0 + 0.05)  # after the delay, the first-order lag (tau ~26 ms) has barely started
    applied = plant.truth()["applied_torque"][0]
    kt = cfg.d("torque_constant_scale")[0]
    assert 0.0 < applied < 0.5 * 0.05 * kt
    plant.step(200, t0 + 0.05)  # 0.4 s later: settled at the torque-constant-scaled command
    assert plant.truth()["applied_torque"][0] == pytest.approx(0.05 * kt, rel=1e-3)


def test_encoder_follows_the_spool_and_the_slack(cfg):
    plant = TwinPlant(cfg)
    plant.layout(get_condition("packing", "test", 0), 0)
    r = plant.params.spool_radius
    turns0 = plant.motor_state(0)[0]
    L0 = plant.truth()["tendon_lengths"][0]
    plant.set_motor_torque(0, 0.04)
    plant.step(400, time.monotonic() + 1.0)
    L1 = plant.truth()["tendon_lengths"][0]
    turns1 = plant.motor_state(0)[0]
    assert L1 < L0 - 0.01  # the left tendon shortened as the body curled
    assert (turns1 - turns0) * 2 * math.pi * r == pytest.approx(L0 - L1, abs=2 / cfg.encoder_counts_per_turn * 2 * math.pi * r + 1e-6)
    # the unloaded right tendon lengthened; its spool lags by at most the slack
    right_len = plant.truth()["tendon_lengths"][1]
    right_spool = plant._spool_len[1]
    assert 0.0 <= right_len - right_spool <= cfg.d("tendon_slack_m")[1] + 1e-9


def test_wall_clock_loop_counts_overruns(cfg):
    plant = TwinPlant(cfg)
    plant.layout(get_condition("packing", "test", 0), 0)
    plant.start()
    try:
        time.sleep(0.6)
        with plant.lock:  # a stall, like a GC pause or a starved core
            time.sleep(0.1)
        time.sleep(0.4)
    finally:
        plant.stop()
    s = plant.stats.as_dict()
    assert s["overruns"] >= 1 and s["lost_s"] >= 0.05, s
    assert s["sim_s"] + s["lost_s"] == pytest.approx(s["wall_s"], abs=0.08), s


def test_hand_placement_error_is_bounded_reproducible_and_judged(cfg):
    spec = get_condition("grasping", "test", 5)
    plant = TwinPlant(cfg)
    a = plant.layout(spec, 7)
    b = TwinPlant(cfg).layout(spec, 7)
    c = TwinPlant(cfg).layout(spec, 8)
    pos, yaw = cfg.placement["position_error_m"].scalar, math.radians(cfg.placement["yaw_error_deg"].scalar)
    for o, p in zip(spec.objects, a.objects):
        assert abs(p.x - o.x) <= pos and abs(p.y - o.y) <= pos and abs(p.yaw - o.yaw) <= yaw
    assert a == b and a != c
    assert plant.spec == a  # the referee judges where the objects really are
    v = plant.verdict()
    assert v.task.value == "grasping" and not v.success
