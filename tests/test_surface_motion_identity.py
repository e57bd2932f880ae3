"""The speed work on the detection against the still background (issue #19) changes no number.

The helpers that replace a numpy call give that call's value to the bit.
"""

import numpy as np

from drumpiv.surface.detect import _median_scratch


def test_median_scratch_is_numpys_median():
    rng = np.random.default_rng(0)
    for i in range(2000):
        n = int(rng.integers(1, 300))
        a = rng.normal(size=n).astype(np.float32 if i % 2 else np.float64)
        if i % 3 == 0:  # ties
            a = np.round(3 * a).astype(a.dtype)
        if i % 7 == 0:
            a[rng.integers(0, n)] = np.nan
        want, got = np.median(a), _median_scratch(a.copy())
        assert got == want or (np.isnan(want) and np.isnan(got)), (i, n, got, want)
