"""Policy contract: spec validation and round trip, observation layout, target integrator,
checkpoint errors, runtime behaviour."""
import numpy as np
import pytest
import torch

from tactile_iht import constants as C
from tactile_iht.policy import (CheckpointError, ObservationBuilder, PolicyRuntime, PolicySpec, load_checkpoint,
                                make_test_checkpoint)


def test_spec_round_trip_and_defaults():
    s = PolicySpec(modality="u3_axis")
    d = s.to_dict()
    s2 = PolicySpec.from_dict(d)
    assert s2 == s
    assert s.obs_dim == 99 and s.history == 30 and s.obs_history == 3
    assert s.action_scale == pytest.approx(1 / 24)
    assert s.policy_from_can == [0, 1, 2, 3, 12, 13, 14, 15, 4, 5, 6, 7, 8, 9, 10, 11]


@pytest.mark.parametrize("field,value,msg", [
    ("modality", "rgb", "unknown tactile modality"),
    ("action_scale", 0.0, "action_scale"),
    ("joint_lower", [0.0] * 15, "joint_lower"),
    ("policy_from_can", [0] * 16, "permutation"),
    ("kind", "critic", "kind"),
    ("history", 2, "history"),
])
def test_spec_rejects_bad_values(field, value, msg):
    with pytest.raises(ValueError, match=msg):
        PolicySpec(**{field: value})


def test_spec_rejects_unknown_field():
    d = PolicySpec().to_dict()
    d["bogus"] = 1
    with pytest.raises(ValueError, match="bogus"):
        PolicySpec.from_dict(d)


def test_next_target_integrates_scales_and_clips():
    s = PolicySpec()
    prev = np.zeros(16)
    a = np.zeros(16)
    a[0], a[1], a[2] = 1.0, -0.5, 3.0          # 3.0 is clipped to 1
    t = s.next_target(prev, a)
    assert t[0] == pytest.approx(1 / 24) and t[1] == pytest.approx(-0.5 / 24) and t[2] == pytest.approx(1 / 24)
    near = C.JOINT_UPPER.copy()
    assert np.allclose(s.next_target(near, np.ones(16)), C.JOINT_UPPER)


def test_action_to_can_inverts_policy_order():
    s = PolicySpec()
    a_can = np.arange(16.0)
    a_pol = C.can_to_policy(a_can)
    assert np.array_equal(s.action_to_can(a_pol), a_can)


def test_observation_layout_hand_built():
    s = PolicySpec(modality="s3_axis")
    b = ObservationBuilder(s, 2)
    q0 = np.tile(np.arange(16.0) * 0.01, (2, 1))
    tac0 = np.zeros((2, 16, 3))
    tac0[:, 3] = [1, -1, 1]                       # taxel 3 -> elements 9, 10, 11
    goal = np.array([[0.05, 0.0, 0.03], [0.08, 0.001, 0.03]])
    b.reset(q0, q0 + 1, tac0, goal=goal)
    # history starts filled with the current reading (not ones)
    assert np.allclose(b.tactile_history()[:, :, 9:12], [1, -1, 1])
    assert np.count_nonzero(b.tactile_history()) == 2 * 30 * 3
    q1 = q0 + 0.5
    b.push(q1, q1 + 1, np.zeros((2, 16, 3)))
    obs = b.actor_obs()
    assert obs.shape == (2, 99)
    # newest row is [q1 (policy order), target1 (policy order)]; goal keeps its axes
    assert np.allclose(obs[0, 64:80], C.can_to_policy(q1[0]))
    assert np.allclose(obs[0, 80:96], C.can_to_policy(q1[0] + 1))
    assert np.allclose(obs[0, 0:16], C.can_to_policy(q0[0]))
    assert np.allclose(obs[:, 96:], goal)
    assert b.proprio_history().shape == (2, 30, 32) and np.allclose(b.proprio_history()[0, -2, :16], C.can_to_policy(q0[0]))
    assert np.count_nonzero(b.tactile_history()[:, -1]) == 0


@pytest.mark.parametrize("modality,expect", [("u3_axis", [1, 1, 1]), ("signed_shear", [1, -1, 0]),
                                             ("normal_only", [0, 0, 1]), ("proprio_only", [0, 0, 0])])
def test_builder_applies_modality_mask(modality, expect):
    b = ObservationBuilder(PolicySpec(modality=modality), 1)
    tac = np.zeros((1, 16, 3))
    tac[0, 0] = [1, -1, 1]
    b.reset(np.zeros((1, 16)), np.zeros((1, 16)), tac)
    assert np.allclose(b.tactile_history()[0, -1, :3], expect)


def test_builder_rejects_bad_shapes():
    b = ObservationBuilder(PolicySpec(), 1)
    with pytest.raises(ValueError, match="tactile must have shape"):
        b.reset(np.zeros((1, 16)), np.zeros((1, 16)), np.zeros((1, 48)))
    with pytest.raises(ValueError, match="non-finite"):
        b.push(np.full((1, 16), np.nan), np.zeros((1, 16)), np.zeros((1, 16, 3)))


def test_checkpoint_round_trip_and_provenance(tmp_path):
    p = make_test_checkpoint(tmp_path / "s.pt", modality="normal_only")
    ck = load_checkpoint(p)
    assert ck.kind == "student" and ck.spec.modality == "normal_only"
    assert ck.spec.obs_norm is not None and len(ck.spec.obs_norm.mean) == 99
    assert ck.sim["substeps"] == 15 and ck.sim["control_hz"] == 20.0
    assert "git_rev" in ck.provenance and "git_diff_sha256" in ck.provenance
    assert p.stat().st_size < 5e6


def test_checkpoint_errors(tmp_path):
    with pytest.raises(CheckpointError, match="not found"):
        load_checkpoint(tmp_path / "missing.pt")
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="cannot read"):
        load_checkpoint(bad)
    other = tmp_path / "other.pt"
    torch.save({"model": {}}, other)
    with pytest.raises(CheckpointError, match="not a tactile_iht.policy checkpoint"):
        load_checkpoint(other)
    t = make_test_checkpoint(tmp_path / "t.pt", kind="teacher")
    with pytest.raises(CheckpointError, match="teacher"):
        PolicyRuntime.from_checkpoint(t)
    # a checkpoint whose weights do not fit its config
    raw = torch.load(make_test_checkpoint(tmp_path / "s.pt"), weights_only=True)
    raw["state_dict"]["control.mu.weight"] = torch.zeros(3, 3)
    torch.save(raw, tmp_path / "mismatch.pt")
    with pytest.raises(CheckpointError, match="do not fit"):
        load_checkpoint(tmp_path / "mismatch.pt").build()


def test_runtime_steps_and_checks(tmp_path):
    rt = PolicyRuntime.from_checkpoint(make_test_checkpoint(tmp_path / "s.pt"))
    q = rt.initial_pose
    rt.reset(q, np.zeros((16, 3)))
    r = rt.step(q, np.zeros((16, 3)))
    assert r.target.shape == (16,) and r.action.shape == (16,) and r.z_hat.shape == (8,)
    assert np.all(np.abs(r.action) <= 1) and np.all(np.abs(r.z_hat) < 1)
    assert np.allclose(r.target, np.clip(np.clip(q, *rt.spec.limits()) + r.action / 24, *rt.spec.limits()))
    r2 = rt.step(q, np.zeros((16, 3)))
    assert np.allclose(r2.target, np.clip(r.target + r2.action / 24, *rt.spec.limits()))
    rt.check_compatible(list(C.JOINT_NAMES), "s3_axis", 30)
    with pytest.raises(ValueError, match="modality"):
        rt.check_compatible(modality="normal_only")
    with pytest.raises(ValueError, match="history"):
        rt.check_compatible(history=10)
    with pytest.raises(ValueError, match="different order"):
        rt.check_compatible(list(reversed(C.JOINT_NAMES)))
    with pytest.raises(ValueError, match="q_measured"):
        rt.reset(np.zeros(15), np.zeros((16, 3)))


def test_long_context_rows_are_strided_ages():
    """long_history 4 every 10 steps before the recent 30: after pushing rows numbered 1..50 (q of
    joint 0 = the row's number), the long rows are rows 20, 30, 40, 50 and the recent ones 21..50."""
    spec = PolicySpec(long_history=4, long_stride=10)
    assert spec.seq_len == 34 and spec.buffer_len == 31
    b = ObservationBuilder(spec, 1)
    tgt, tac = np.zeros((1, 16)), np.zeros((1, 16, 3))
    q = np.zeros((1, 16))
    b.reset(q, tgt, tac)
    for k in range(1, 51):
        q[0, 0] = k
        b.push(q, tgt, tac)
    slot = int(np.flatnonzero(np.asarray(spec.policy_from_can) == 0)[0])   # joint 0's policy slot
    rows = b.proprio_history()[0, :, slot]
    assert rows[:4].tolist() == [20, 30, 40, 50] and rows[4:].tolist() == list(range(21, 51))
    assert b.tactile_history().shape == (1, 34, 48)


def test_old_observation_spec_is_refused():
    d = PolicySpec().to_dict()
    d["version"] = 1
    del d["long_history"], d["long_stride"]
    with pytest.raises(ValueError, match="version 1 is not supported.*displacement from the start"):
        PolicySpec.from_dict(d)
