"""Discrete Fréchet distance (Eiter & Mannila 1994) and the closest equal-length training segment.

Hand-written because no maintained library fits: ``frechetdist`` (last release 2019) recurses in
pure Python, ``similaritymeasures`` loops in Python per cell, and ``fred-frechet`` compares one pair
of curves at a time; none searches every equal-length window of a training set, which is what the
paper's trajectory distance needs. Here the O(nm) dynamic programme

    ca[i, j] = max(c[i, j], min(ca[i-1, j], ca[i-1, j-1], ca[i, j-1])),   ca[0, 0] = c[0, 0]

runs along anti-diagonals (cells i + j = k depend only on diagonals k-1 and k-2), vectorised over
cells of a diagonal *and* over all candidate windows at once, so a query is O(n + m) numpy calls.
The window search is exact: the lock-step coupling gives an upper bound, three cheap lower bounds
(endpoints, and the two directed Hausdorff distances) discard most windows, the rest are visited
in increasing order of their bound with the DP abandoning a window as soon as it cannot win, and
the search stops once no remaining window's bound can beat the best distance found.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np
import numpy.typing as npt
from scipy import ndimage
from scipy.spatial.distance import cdist

from server.analysis.exceptions import AnalysisError

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

_WINDOW_BATCH = 2048  # windows per vectorised DP pass (memory ~ 3 * n * batch floats)


def _as_curve(name: str, curve: npt.ArrayLike) -> FloatArray:
    array = np.asarray(curve, dtype=np.float64)
    if array.ndim == 1:
        array = array[:, None]
    if array.ndim != 2 or array.shape[0] == 0:
        raise AnalysisError(f"{name} must be a non-empty (length, dim) curve, got shape {array.shape}")
    if not np.isfinite(array).all():
        raise AnalysisError(f"{name} contains NaN or inf")
    return array


def _frechet_windows(cost: FloatArray, offsets: IntArray, m: int, bound: float = math.inf) -> FloatArray:
    """Discrete Fréchet distance of the n x m grids ``cost[i, w + j]`` for each w in ``offsets``.

    cost: (n, L) pairwise distances; offsets: (W,) window starts with w + m <= L. Returns (W,).
    Windows that cannot come in under ``bound`` are abandoned early and reported as inf: every
    coupling visits one of any two consecutive anti-diagonals and ca never decreases along it, so
    once both diagonals' minima reach the bound the window's distance does too.
    """
    n = cost.shape[0]
    result = np.full(offsets.shape[0], np.inf)
    alive = np.arange(offsets.shape[0])  # indices into result of the windows still computed
    offsets = offsets.copy()
    # Three rotating diagonal buffers: row r + 1 holds grid row r, row 0 is an inf pad (row -1,
    # never written). Every other read is of a cell written on its own diagonal, except at the
    # column-0 cell (k, 0), which is handled explicitly, so stale rows are never used.
    buffers = [np.full((n + 1, offsets.shape[0]), np.inf) for _ in range(3)]
    previous_min = np.full(offsets.shape[0], np.inf)
    for k in range(n + m - 1):
        lo, hi = max(0, k - m + 1), min(k, n - 1)
        rows = np.arange(lo, hi + 1)  # (len,)
        c = cost[rows[:, None], offsets[None, :] + (k - rows)[:, None]]  # (len, W)
        new, prev1, prev2 = buffers[k % 3], buffers[(k - 1) % 3], buffers[(k - 2) % 3]
        if k == 0:
            new[1] = c[0]
            values = new[1:2]
        else:
            up = prev1[lo : hi + 1]  # ca[i-1, j] (the pad row gives inf at i = 0)
            best_prev = np.minimum(np.minimum(up, prev1[lo + 1 : hi + 2]), prev2[lo : hi + 1])
            if hi == k:  # cell (k, 0): ca[i, j-1] and ca[i-1, j-1] lie outside the grid
                best_prev[-1] = up[-1]
            values = np.maximum(c, best_prev)
            new[lo + 1 : hi + 2] = values
        if math.isfinite(bound):
            diagonal_min = values.min(axis=0)  # (W,)
            keep = np.minimum(diagonal_min, previous_min) < bound
            previous_min = diagonal_min
            if not keep.all() and (k % 8 == 0 or keep.sum() < keep.size // 2):
                alive, offsets, previous_min = alive[keep], offsets[keep], previous_min[keep]
                buffers = [b[:, keep] for b in buffers]
                if alive.size == 0:
                    return result
    result[alive] = buffers[(n + m - 2) % 3][n]
    return result


def _sliding_min(values: FloatArray, width: int) -> FloatArray:
    """Minimum over every window of ``width`` on the last axis: out[..., w] = min values[..., w:w+width]."""
    filtered = ndimage.minimum_filter1d(values, width, axis=-1, mode="nearest")
    start = width // 2  # the filter's window for output k is centred at k
    out: FloatArray = filtered[..., start : start + values.shape[-1] - width + 1]
    return out


def _sliding_max(values: FloatArray, width: int) -> FloatArray:
    """Maximum over every window of ``width`` along the last axis."""
    filtered = ndimage.maximum_filter1d(values, width, axis=-1, mode="nearest")
    start = width // 2
    out: FloatArray = filtered[..., start : start + values.shape[-1] - width + 1]
    return out


def _lock_step(cost: FloatArray, n: int) -> FloatArray:
    """max_i cost[i, w + i] for every w in 0..L-n: the lock-step coupling, an upper bound.

    A read-only strided view of the diagonals (element (i, w) at flat index i (L + 1) + w)."""
    flat = np.ascontiguousarray(cost).ravel()
    length = cost.shape[1]
    step = flat.strides[0]
    diagonals = np.lib.stride_tricks.as_strided(
        flat, shape=(n, length - n + 1), strides=(step * (length + 1), step), writeable=False
    )
    out: FloatArray = diagonals.max(axis=0)
    return out


def discrete_frechet(p: npt.ArrayLike, q: npt.ArrayLike) -> float:
    """Discrete Fréchet distance between curves p (n, D) and q (m, D), Euclidean ground metric."""
    p_curve, q_curve = _as_curve("p", p), _as_curve("q", q)
    if p_curve.shape[1] != q_curve.shape[1]:
        raise AnalysisError(f"curves differ in dimension: {p_curve.shape[1]} vs {q_curve.shape[1]}")
    cost = cdist(p_curve, q_curve)  # (n, m)
    return float(_frechet_windows(cost, np.zeros(1, dtype=np.int64), q_curve.shape[0])[0])


class SegmentMatch(NamedTuple):
    """The training segment closest to a query in discrete Fréchet distance."""

    distance: float  # nan when no training trajectory is as long as the query
    trajectory: int  # index into the training trajectories (-1 when none)
    start: int  # first tick of the segment inside that trajectory (-1 when none)


def closest_segment(
    query: npt.ArrayLike,
    trajectories: Sequence[npt.ArrayLike],
    batch: int = _WINDOW_BATCH,
) -> SegmentMatch:
    """Minimum discrete Fréchet distance from ``query`` (n, D) to any length-n contiguous window
    of any training trajectory (L_k, D); windows never span two trajectories."""
    curve = _as_curve("query", query)
    n, dim = curve.shape
    if batch < 1:
        raise AnalysisError(f"batch must be >= 1, got {batch}")
    parts = [_as_curve(f"trajectories[{i}]", t) for i, t in enumerate(trajectories)]
    if any(part.shape[1] != dim for part in parts):
        raise AnalysisError(f"every training trajectory must have dimension {dim}")
    owners, starts, global_starts, chunks = [], [], [], []
    offset = 0
    for index, part in enumerate(parts):
        n_windows = part.shape[0] - n + 1
        if n_windows > 0:
            local = np.arange(n_windows)
            owners.append(np.full(n_windows, index))
            starts.append(local)
            global_starts.append(offset + local)
            chunks.append(part)
            offset += part.shape[0]
    if not chunks:
        return SegmentMatch(math.nan, -1, -1)
    owner, local_start = np.concatenate(owners), np.concatenate(starts)
    window_start = np.concatenate(global_starts).astype(np.int64)  # (W,) into the concatenation
    cost = cdist(curve, np.concatenate(chunks))  # (n, L_total)
    # Lower bounds (every coupling pairs first with first and last with last, matches every
    # query point to some window point and every window point to some query point) and an upper
    # bound (the lock-step coupling i <-> i of the equal-length window), all O(n L).
    row_min = _sliding_min(cost, n)[:, window_start]  # (n, W)
    column_min = _sliding_max(cost.min(axis=0), n)[window_start]  # (W,)
    lower = np.maximum.reduce(
        [cost[0, window_start], cost[n - 1, window_start + n - 1], row_min.max(axis=0), column_min]
    )
    lock_step = _lock_step(cost, n)[window_start]  # (W,)
    best_index = int(np.argmin(lock_step))
    best = float(lock_step[best_index])
    order = np.argsort(lower, kind="stable")
    order = order[lower[order] < best]
    for first in range(0, order.shape[0], batch):
        picked = order[first : first + batch]
        if lower[picked[0]] >= best:
            break
        distances = _frechet_windows(cost, window_start[picked], n, bound=best)
        arg = int(np.argmin(distances))
        if distances[arg] < best:
            best, best_index = float(distances[arg]), int(picked[arg])
    return SegmentMatch(best, int(owner[best_index]), int(local_start[best_index]))
