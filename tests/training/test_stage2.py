"""Stage 2's pieces: the held-out R^2, the FIFO buffer, and a tiny end-to-end run that logs the
held-out metric and writes a student with the long context."""
import csv

import numpy as np
import pytest

from tactile_iht.policy.checkpoint import load_checkpoint
from training.stage2 import Buffer, r2_score


def test_r2_by_hand():
    t = np.array([[0.0, 1.0], [2.0, 1.0], [4.0, 4.0]])
    p = np.array([[1.0, 1.0], [2.0, 2.0], [3.0, 4.0]])
    ss_res = 1 + 0 + 1 + 0 + 1 + 0
    ss_tot = (4 + 0 + 4) + (1 + 1 + 4)          # about each column's mean (2, 2)
    assert r2_score(p, t) == pytest.approx(1 - ss_res / ss_tot)
    assert r2_score(t, t) == 1.0
    assert r2_score(np.tile(t.mean(0), (3, 1)), t) == pytest.approx(0.0)   # predicting the mean


def test_buffer_is_a_fifo_of_compact_samples():
    b = Buffer(5, obs_dim=2, seq=3, z_dim=1, a_dim=1)
    for k in range(3):   # 3 batches of 2: the first batch's oldest sample is overwritten
        obs = np.full((2, 2), k, np.float32)
        b.add(obs, np.full((2, 3, 32), 0.5 + k, np.float32), np.full((2, 3, 48), -1, np.float32),
              np.full((2, 1), k, np.float32), np.zeros((2, 1), np.float32))
    assert b.n == 5 and sorted(b.z[:, 0].tolist()) == [0, 1, 1, 2, 2]
    assert b.tactile.dtype == np.int8 and b.proprio.dtype == np.float16
    o, ph, th, z, mu = b.sample(64, np.random.default_rng(0))
    assert set(np.unique(th.numpy())) == {-1.0} and ph.shape == (64, 3, 32)
    assert np.allclose(ph.numpy()[:, 0, 0], 0.5 + z.numpy()[:, 0])    # rows stay together


def test_tiny_run_logs_the_held_out_r2(tmp_path):
    from training.stage1 import PPOConfig, train as train_teacher
    from training.stage2 import StudentConfig, train
    from tactile_iht.envs.config import EnvConfig
    t = train_teacher(PPOConfig(total_steps=32, horizon=8, epochs=1, minibatch=16,
                                env=EnvConfig(num_envs=4, tactile=False, seed=1)), tmp_path / "t")
    cfg = StudentConfig(total_steps=64, horizon=8, buffer_size=100, updates_per_rollout=2, minibatch=8,
                        eval_every=32, eval_envs=2, eval_steps=6, eval_skip=2, long_history=3, long_stride=4,
                        env=EnvConfig(num_envs=4, tactile=True, n_points=100, seed=2))
    p = train(cfg, t, tmp_path / "s")
    ck = load_checkpoint(p, expect_kind="student")
    assert (ck.spec.long_history, ck.spec.long_stride, ck.spec.history) == (3, 4, 30)
    assert ck.network.ff_dim == cfg.ff_dim and "eval/r2_z" in ck.training["eval"]
    rows = list(csv.DictReader(open(tmp_path / "s" / "scalars.csv")))
    r2 = [float(r["eval/r2_z"]) for r in rows if r.get("eval/r2_z")]
    assert len(r2) >= 2 and all(np.isfinite(r2))
    assert ck.build().encoder.seq_len == 33
