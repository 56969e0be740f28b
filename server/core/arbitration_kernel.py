"""One arbitration tick as a compiled kernel: the equations of ``server.core.arbitration``, per group.

Why a numba kernel and not numpy: the arrays are tiny (7 DoFs, 3 groups), so the vectorised
numpy version spends its time in ~40 ufunc calls of ~0.7 us each (p50 29 us, p99 ~65 us on the
CI machine), while the loop itself is a few hundred flops. numba (already installed with
robosuite) compiles the same arithmetic into one call of under a microsecond, which keeps the
30 Hz loop's arbitration far below its 50 us p99 budget. The maths is still pure: no I/O, no
clock, no state outside the arguments. ``server.core.arbitration.arbitrate`` validates inputs, picks
the mode's flags and wraps the outputs; the documented choices live in that module's docstring.

The kernel is compiled once for one signature (read-only C-contiguous float64 inputs, which
writable arrays also match) and cached on disk, so importing the module compiles at most once
per machine and no tick ever waits for the JIT.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Final

import numba
import numpy as np
import numpy.typing as npt
from numba import types

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

# Rule codes (``server.core.arbitration.Rule`` -> int) understood by the kernel.
RULE_BLEND: Final = 0
RULE_FIXED: Final = 1
RULE_GATE: Final = 2
RULE_HUMAN: Final = 3
RULE_POLICY: Final = 4

# Status codes.
OK: Final = 0
POLICY_NOT_FINITE: Final = 1
HUMAN_NOT_FINITE: Final = 2

# Rows of ``out_group`` (n_groups columns) and ``out_dim`` (action_dim columns).
ROW_SIMILARITY, ROW_MAGNITUDE, ROW_ALPHA_TARGET, ROW_ALPHA, ROW_ACTIVE = 0, 1, 2, 3, 4
N_GROUP_ROWS: Final = 5
ROW_BLENDED, ROW_TARGET = 0, 1
N_DIM_ROWS: Final = 2

_TINY: Final = float(np.finfo(np.float64).tiny)


def _sigmoid_source(w: float, magnitude: float, beta: float, delta: float) -> float:
    """f(w, M) = 1 / (1 + exp(-beta (w - M - delta))) as (1 + tanh(x / 2)) / 2 (cannot overflow)."""
    return 0.5 + 0.5 * math.tanh(0.5 * beta * (w - magnitude - delta))


# Compiled before the kernel, which calls it through this global.
_sigmoid: Callable[[float, float, float, float], float] = numba.njit(
    types.float64(*(types.float64,) * 4), cache=True
)(_sigmoid_source)


def _alpha_target_source(
    rule: int,
    active: bool,
    any_active: bool,
    similarity: float,
    confidence: float,
    magnitude: float,  # 0 when the mode drops M
    use_similarity: bool,
    use_confidence: bool,
    fixed_alpha: float,
    beta: float,
    delta: float,
) -> float:
    """alpha_tgt of one group under ``rule``."""
    if rule in (RULE_POLICY, RULE_HUMAN):
        return 1.0 if rule == RULE_POLICY else 0.0
    if rule == RULE_GATE:  # HG-DAgger: every group goes to the human while any is controlled
        return 0.0 if any_active else 1.0
    if not active:
        return 1.0
    if rule == RULE_FIXED:
        return fixed_alpha
    # RULE_BLEND and its ablations: the kept sigmoid factors, f(1, M) if neither S nor C is kept.
    target = 1.0 if (use_similarity or use_confidence) else _sigmoid(1.0, magnitude, beta, delta)
    if use_similarity:
        target *= _sigmoid(similarity, magnitude, beta, delta)
    if use_confidence:
        target *= _sigmoid(confidence, magnitude, beta, delta)
    return target


_alpha_target: Callable[..., float] = numba.njit(
    types.float64(
        types.int64,
        *(types.boolean,) * 2,
        *(types.float64,) * 3,
        *(types.boolean,) * 2,
        *(types.float64,) * 3,
    ),
    cache=True,
)(_alpha_target_source)


def _group_statistics_source(
    h: FloatArray, r: FloatArray, group_of: IntArray, deadzone: float, out_group: FloatArray
) -> bool:
    """S_j, M_j and "intervening" per group into ``out_group``; returns whether any group is."""
    n_groups = out_group.shape[1]
    hh = np.zeros(n_groups)
    rr = np.zeros(n_groups)
    hr = np.zeros(n_groups)
    for i in range(h.shape[0]):
        g = group_of[i]
        if g >= 0:
            hh[g] += h[i] * h[i]
            rr[g] += r[i] * r[i]
            hr[g] += h[i] * r[i]
    any_active = False
    for g in range(n_groups):
        h_norm = math.sqrt(hh[g])
        active = h_norm > deadzone
        any_active = any_active or active
        if active:
            cosine = hr[g] / max(h_norm * math.sqrt(rr[g]), _TINY)  # zero policy part -> S = 0
            out_group[ROW_SIMILARITY, g] = min(max(cosine, -1.0), 1.0)
            out_group[ROW_MAGNITUDE, g] = min(h_norm, 1.0)
            out_group[ROW_ACTIVE, g] = 1.0
        else:  # inside the deadzone: not controlled, nothing to disagree with
            out_group[ROW_SIMILARITY, g] = 1.0
            out_group[ROW_MAGNITUDE, g] = 0.0
            out_group[ROW_ACTIVE, g] = 0.0
    return any_active


_VECTOR = types.Array(types.float64, 1, "C", readonly=True)
_INDEX = types.Array(types.int64, 1, "C", readonly=True)
_OUT = types.Array(types.float64, 2, "C")

_group_statistics: Callable[..., bool] = numba.njit(
    types.boolean(_VECTOR, _VECTOR, _INDEX, types.float64, _OUT), cache=True
)(_group_statistics_source)


def _arbitrate_tick(
    h: FloatArray,  # (dim,) human command (zeros when there is none)
    r: FloatArray,  # (dim,) policy action
    previous: FloatArray,  # (n_groups,) previous smoothed alpha
    group_of: IntArray,  # (dim,) group index of each DoF, -1 for the gripper
    rule: int,
    use_similarity: bool,
    use_confidence: bool,
    use_magnitude: bool,
    fixed_alpha: float,
    smooth_release: bool,
    confidence: float,
    beta: float,
    delta: float,
    ema_lambda: float,
    deadzone: float,
    human_present: bool,
    human_gripper_active: bool,
    human_targets: bool,
    out_group: FloatArray,  # (N_GROUP_ROWS, n_groups), written
    out_dim: FloatArray,  # (N_DIM_ROWS, dim), written
) -> int:
    dim = h.shape[0]
    # Finiteness: one sum of squares per vector (NaN/inf, or values so large they overflow).
    hh_all = 0.0
    rr_all = 0.0
    for i in range(dim):
        hh_all += h[i] * h[i]
        rr_all += r[i] * r[i]
    if not math.isfinite(rr_all):
        return POLICY_NOT_FINITE
    if not math.isfinite(hh_all):
        return HUMAN_NOT_FINITE

    any_active = _group_statistics(h, r, group_of, deadzone, out_group)

    for g in range(previous.shape[0]):
        target = _alpha_target(
            rule,
            out_group[ROW_ACTIVE, g] > 0.0,
            any_active,
            out_group[ROW_SIMILARITY, g],
            confidence,
            out_group[ROW_MAGNITUDE, g] if use_magnitude else 0.0,
            use_similarity,
            use_confidence,
            fixed_alpha,
            beta,
            delta,
        )
        out_group[ROW_ALPHA_TARGET, g] = target
        if rule in (RULE_POLICY, RULE_HUMAN):
            alpha = target  # fixed modes have nothing to smooth
        elif not smooth_release and target >= previous[g]:
            alpha = target  # smooth only while control moves to the human; hand back at once
        else:
            alpha = ema_lambda * previous[g] + (1.0 - ema_lambda) * target
        out_group[ROW_ALPHA, g] = alpha

    human_gripper = human_present and (
        human_gripper_active or rule == RULE_HUMAN or (rule == RULE_GATE and any_active)
    )
    for i in range(dim):
        g = group_of[i]
        if g < 0:  # the gripper is not blended
            value = h[i] if human_gripper else r[i]
            out_dim[ROW_BLENDED, i] = value
            out_dim[ROW_TARGET, i] = value
            continue
        controlled = out_group[ROW_ACTIVE, g] > 0.0
        human_i = h[i] if controlled else 0.0  # the deadzone zeroes the whole group
        alpha = out_group[ROW_ALPHA, g]
        blended = human_i + alpha * (r[i] - human_i)
        out_dim[ROW_BLENDED, i] = blended
        out_dim[ROW_TARGET, i] = human_i if (human_targets and controlled) else blended
    return OK


_SIGNATURE = types.int64(
    _VECTOR,
    _VECTOR,
    _VECTOR,
    _INDEX,
    types.int64,
    *(types.boolean,) * 3,
    types.float64,
    types.boolean,
    *(types.float64,) * 5,
    *(types.boolean,) * 3,
    _OUT,
    _OUT,
)

arbitrate_tick: Callable[..., int] = numba.njit(_SIGNATURE, cache=True, nogil=True)(_arbitrate_tick)
"""The compiled kernel (``_arbitrate_tick`` is its pure-Python source)."""
