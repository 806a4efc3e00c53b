"""training.z_probe: the decodability probe against hand-made latents with a known answer."""
import numpy as np

from tactile_iht.envs.iht_env import PRIV_DIM, PRIV_LAYOUT
from training.z_probe import probe, ridge_r2


def test_ridge_r2_is_one_for_a_linear_target_and_zero_for_noise():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(4000, 8))
    train = np.arange(4000) % 2 == 0
    y = x @ rng.normal(size=(8, 3)) + 0.5
    assert ridge_r2(x, y, train) > 0.999
    assert abs(ridge_r2(x, rng.normal(size=(4000, 2)), train)) < 0.01


def test_probe_names_what_the_latent_carries_and_what_the_estimate_lost():
    """z carries com_pos (linearly) and nothing of mass; z_hat keeps z's dims 4-7 and is noise on
    0-3, where com_pos lives: com_pos decodable from z, not from z_hat; per-dim R^2 ~1 on 4-7."""
    rng = np.random.default_rng(1)
    n, envs = 6000, 60
    priv = rng.normal(size=(n, PRIV_DIM))
    z = rng.normal(size=(n, 8))
    z[:, :3] = priv[:, :3]                                  # com_pos is the first group (3 values)
    z_hat = z.copy()
    z_hat[:, :4] = rng.normal(size=(n, 4))
    r = probe({"z": z, "z_hat": z_hat, "priv": priv, "env": np.arange(n) % envs})
    assert PRIV_LAYOUT[0] == ("com_pos", 3)
    g = r["groups"]
    assert g["com_pos"]["from_z"] > 0.99 and g["com_pos"]["from_z_hat"] < 0.01, g["com_pos"]
    assert abs(g["mass"]["from_z"]) < 0.01, g["mass"]
    assert all(q > 0.999 for q in r["r2_per_dim"][4:]) and all(q < 0 for q in r["r2_per_dim"][:4]), r["r2_per_dim"]
