"""z_hat dispersion, its bootstrap CI and correlation with success, and the t-SNE embedding."""
import math

import numpy as np
import pytest
from conftest import cluster, make_rollout

from tactile_iht.analysis import (InputError, Rollout, bootstrap_dispersion, dispersion, dispersion_table,
                                  success_correlation, tsne_embedding)
from tactile_iht.analysis.rollout import check_extrinsics

# Mean norm of an isotropic 8-D Gaussian with standard deviation s: s sqrt(2) G(9/2) / G(4).
CHI8_MEAN = math.sqrt(2) * math.gamma(4.5) / math.gamma(4.0)  # 2.7416


def test_dispersion_by_hand():
    z = np.zeros((2, 8))
    z[1, 0] = 2.0
    assert dispersion(z) == pytest.approx(1.0)        # centroid (1, 0, ...): both points at 1
    z = np.zeros((4, 8))
    z[:, :2] = [[1, 1], [1, -1], [-1, 1], [-1, -1]]
    assert dispersion(z) == pytest.approx(math.sqrt(2))


def test_two_clusters_dispersion_ordering_and_value():
    tight = [make_rollout(f"t{i}", "S3-Axis", z_centre=0.0, z_sigma=0.1, seed=i) for i in range(4)]
    wide = [make_rollout(f"w{i}", "U3-Axis", z_centre=5.0, z_sigma=1.0, seed=10 + i, success=False) for i in range(4)]
    rows = dispersion_table(tight + wide, by=("policy",), n_boot=200)
    by = {r["policy"]: r for r in rows}
    t, w = by["S3-Axis"], by["U3-Axis"]
    assert t["dispersion"] == pytest.approx(0.1 * CHI8_MEAN, rel=0.05)
    assert w["dispersion"] == pytest.approx(1.0 * CHI8_MEAN, rel=0.05)
    assert t["ci_low"] <= t["dispersion"] <= t["ci_high"]
    assert t["ci_high"] < w["ci_low"]                   # well separated: the intervals do not overlap
    assert (t["n_rollouts"], t["n_samples"], t["success_rate"]) == (4, 800, 1.0)
    assert w["success_rate"] == 0.0


def test_bootstrap_is_reproducible_and_single_rollout_uses_blocks():
    zs = [cluster(200, 0.0, 1.0, s) for s in range(3)]
    assert bootstrap_dispersion(zs, 100, seed=3) == bootstrap_dispersion(zs, 100, seed=3)
    d, lo, hi = bootstrap_dispersion([zs[0]], 200, seed=0)
    assert d == pytest.approx(dispersion(zs[0]))
    assert lo < d < hi and hi - lo < 0.5 * d


def test_cluster_bootstrap_sees_between_rollout_spread():
    # Rollouts with tight z but different centres: the group is dispersed, and resampling whole
    # rollouts makes the interval wide (sample-level resampling would make it tiny).
    zs = [cluster(200, float(c), 0.01, c) for c in range(4)]
    d, lo, hi = bootstrap_dispersion(zs, 300, seed=0)
    assert hi - lo > 0.3 * d


def test_dispersion_correlates_negatively_with_success():
    rs = [make_rollout(f"ok{i}", "A", z_sigma=0.1, seed=i, success=True) for i in range(5)]
    rs += [make_rollout(f"bad{i}", "B", z_sigma=1.0, seed=20 + i, success=False) for i in range(5)]
    rows = dispersion_table(rs, by=("policy",), n_boot=50)
    per_rollout, per_group = success_correlation(rs, rows)
    assert per_rollout["statistic"] == "point-biserial r"
    assert per_rollout["n"] == 10
    assert per_rollout["value"] < -0.9 and per_rollout["p_value"] < 1e-3
    assert per_group["n"] == 2 and math.isnan(per_group["value"]) and "at least 3" in per_group["note"]


def test_correlation_undefined_cases_say_why():
    rs = [make_rollout(f"r{i}", "A", seed=i, success=True) for i in range(4)]
    (row,) = success_correlation(rs)
    assert math.isnan(row["value"]) and row["note"] == "all outcomes are equal (no variation in success)"
    rs[0].success = None
    rs[1].success = None
    (row,) = success_correlation(rs)
    assert row["n"] == 2 and "has 2" in row["note"]


def test_tsne_separates_well_separated_clusters():
    rs = [make_rollout("a", "A", z_centre=0.0, z_sigma=0.1, seed=1, duration=6.0),
          make_rollout("b", "B", z_centre=5.0, z_sigma=0.1, seed=2, duration=6.0)]
    y, owner = tsne_embedding(rs, max_points=200, seed=0)
    assert y.shape == (200, 2) and list(np.bincount(owner)) == [100, 100]
    ca, cb = y[owner == 0].mean(0), y[owner == 1].mean(0)
    spread = max(np.linalg.norm(y[owner == i] - y[owner == i].mean(0), axis=1).max() for i in (0, 1))
    assert np.linalg.norm(ca - cb) > 2 * spread
    y2, _ = tsne_embedding(rs, max_points=200, seed=0)
    np.testing.assert_array_equal(y, y2)                # fixed seed: the same picture


def test_extrinsics_checks_name_the_problem():
    with pytest.raises(InputError, match=r"x: no estimated extrinsics z_hat \(8 values z_0..z_7\)"):
        check_extrinsics(Rollout(name="x", policy="A"))
    with pytest.raises(InputError, match=r"x: z_hat has shape \(5, 7\), expected \(Tz, 8\)"):
        check_extrinsics(Rollout(name="x", policy="A", z_hat=np.zeros((5, 7))))
