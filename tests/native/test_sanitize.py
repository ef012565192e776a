"""GaussianCloud.sanitized() drops exactly the Gaussians with a non-finite value, checked against numpy's
element-wise isfinite: also where finite values sum past float32's range (the row-sum shortcut must recheck them)
and where +inf and -inf in one row sum to NaN."""

from __future__ import annotations

import warnings

import numpy as np

import splatray as sr

BIG = np.float32(3e38)  # finite; two of them sum to inf in float32


def test_sanitized_drops_exactly_the_rows_with_a_non_finite_value():
    rng = np.random.default_rng(3)
    n = 64
    q = rng.normal(size=(n, 4))
    cloud = sr.GaussianCloud(rng.normal(size=(n, 3)), np.full((n, 3), 0.1), q / np.linalg.norm(q, axis=1,
                             keepdims=True), np.full(n, 0.5), rng.normal(0, 0.3, (n, 16, 3)), source="rows")
    cloud.sh[1, 3:6, :] = BIG                      # finite, the row sum overflows: kept
    cloud.sh[2, 7, 0], cloud.sh[2, 8, 1] = BIG, -BIG  # finite, the sum cancels: kept
    cloud.sh[3, 15, 2] = np.inf
    cloud.sh[4, 0, 0], cloud.sh[4, 1, 0] = np.inf, -np.inf  # sums to NaN
    cloud.means[5, 1] = np.nan
    cloud.scales[6, 2] = -np.inf
    cloud.rotations[7, 0] = np.nan
    cloud.opacities[8] = np.inf
    expected = np.ones(n, bool)
    for field in ("means", "scales", "rotations", "opacities", "sh"):
        values = getattr(cloud, field)
        expected &= np.isfinite(values.reshape(n, -1)).all(1)
    assert list(np.flatnonzero(~expected)) == [3, 4, 5, 6, 7, 8]

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        clean = cloud.sanitized()
    assert any("6 with non-finite values dropped" in str(w.message) for w in caught)
    np.testing.assert_array_equal(clean.sh, cloud.sh[expected])
    np.testing.assert_array_equal(clean.means, cloud.means[expected])
