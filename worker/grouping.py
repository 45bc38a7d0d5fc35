"""Per-group reductions of flat arrays (groups = superpixel ids), vectorised by sorting."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray


def group_median(groups: NDArray[np.int64], values: NDArray[np.float64], count: int) -> NDArray[np.float64]:
    """(count,) median of `values` per group id in [0, count) (NaN for empty groups)."""
    out = np.full(count, np.nan)
    if groups.size == 0:
        return out
    order = np.lexsort((values, groups))
    g = groups[order]
    v = values[order]
    start = np.searchsorted(g, np.arange(count), side="left")
    end = np.searchsorted(g, np.arange(count), side="right")
    nonempty = end > start
    lo = (start + (end - start - 1) // 2)[nonempty]
    hi = (start + (end - start) // 2)[nonempty]
    out[nonempty] = 0.5 * (v[lo] + v[hi])
    return out
