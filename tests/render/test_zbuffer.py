"""The z-buffer's draw order (render/zbuffer.py)."""

from __future__ import annotations

import numpy as np
import pytest
from numba import njit

from datafactory.render.zbuffer import stable_order


@njit
def _merge_sort_reference(keys):
    """The order the kernel took before (numba's merge sort)."""
    return np.argsort(keys, kind="mergesort")


@pytest.mark.parametrize("n", [0, 1, 2, 7, 300, 5000])
def test_stable_order_is_the_merge_sorts_permutation(rng, n):
    """The radix sort gives the permutation of a stable sort (the one the kernel's merge
    sort gave): random keys, many ties, both zeros, infinities, NaNs, negatives."""
    draws = [
        rng.normal(size=n) * 10.0,
        np.round(rng.normal(size=n), 1),  # many ties
        rng.choice(np.array([0.0, -0.0, 1e-300, -1e-300, np.inf, -np.inf, np.nan, 2.5]), n),
        rng.random(n) * 3.0 + 0.2,  # camera depths: one sign, nearby exponents
        np.full(n, 1.25),
    ]
    for keys in draws:
        got = stable_order(np.ascontiguousarray(keys))
        np.testing.assert_array_equal(got, _merge_sort_reference(keys))
        np.testing.assert_array_equal(got, np.argsort(keys, kind="stable"))
        assert got.dtype == np.int64
