"""The BlenDAgger arbitration function: pure maths, no I/O, no clock, no globals.

Implements the paper's "Arbitration Function" section (Formulation):

    S_j   = h_j . r_j / (|h_j| |r_j|)                       cosine similarity per DoF group
    C     = 1 - u_hat                                        policy confidence (an input here)
    M_j   = min(|h_j|, 1)                                    human input magnitude
    f(w, M) = 1 / (1 + exp(-beta (w - M - delta)))           beta = 10, delta = 0.5
    alpha_tgt_j = f(S_j, M_j) f(C, M_j)   if the human controls group j, else 1
    alpha_j = lambda alpha_prev_j + (1 - lambda) alpha_tgt_j  lambda = 0.5
    blended_j = (1 - alpha_j) h_j + alpha_j r_j

The per-tick arithmetic runs in a compiled numba kernel (``server.core.arbitration_kernel``, which
says why); this module owns the types, the modes, input validation and the documented choices.

Choices the paper leaves open, made here and tested in ``tests/server/test_arbitration.py``:

* **Zero-length vectors.** A group whose human part is zero (after the deadzone) is not being
  controlled: alpha_tgt = 1 and S = 1 is reported (nothing to disagree with). A group whose
  *policy* part is zero while the human pushes gets S = 0: a resting policy gives no evidence
  of agreement or disagreement, so the cosine's neutral (orthogonal) value is used.
* **Groups.** Every action index belongs to exactly one DoF group, except the gripper.
* **Deadzone.** Each group's human vector is zeroed when its norm is at or below
  ``deadzone``; above it the vector passes unchanged, so M equals the paper's |h_j|.
  "Intervening" for a group means M_j > 0 after the deadzone; overall means any group.
* **Removing a component (ablations).** Removing similarity or confidence drops its sigmoid
  factor from the product (its neutral multiplicative value is 1). Removing magnitude sets
  M := 0 inside the remaining sigmoids (its neutral additive value). With neither S nor C
  kept ("only magnitude") the single factor f(1, M) is used, i.e. the sigmoid of perfect
  agreement shifted by the magnitude, so alpha still falls from ~1 to ~0 as M goes 0 -> 1.
* **HG-DAgger.** While the human intervenes in any group, alpha_tgt = 0 for *all* groups
  (the human takes every DoF); otherwise 1. The same EMA is applied at the start of an
  intervention, as the paper states; at the end alpha returns to 1 at once unless
  ``smooth_release`` is set (the paper only mentions smoothing the start).
* **Gripper.** Not blended: the human's gripper command overrides while the operator holds
  the gripper control (``human_gripper_active``) and, in gated/teleoperation modes, while
  intervening; otherwise the policy's gripper command passes through.
* **Training target.** ``TrainingTarget.BLENDED`` (default) records the executed blended action;
  ``TrainingTarget.HUMAN`` (the "human action targets" ablation) records the human's command
  in the groups they control and the executed action elsewhere.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field
from typing import Final, NamedTuple

import numpy as np
import numpy.typing as npt

from server.core import arbitration_kernel as kernel

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]


class ArbitrationError(ValueError):
    """Raised for inputs the arbitration refuses (NaN/inf, wrong shape, bad configuration)."""


class Rule(enum.Enum):
    """How alpha_tgt is produced for a controlled group."""

    BLEND = "blend"  # the paper's sigmoid product (and its ablations)
    FIXED = "fixed"  # a constant alpha while controlled
    GATE = "gate"  # HG-DAgger: 0 on every group while intervening
    HUMAN = "human"  # pure teleoperation: alpha = 0 always
    POLICY = "policy"  # autonomous: alpha = 1 always


class TrainingTarget(enum.Enum):
    """Which action a tick records as the training target."""

    BLENDED = "blended"
    HUMAN = "human"


@dataclass(frozen=True)
class ArbitrationMode:
    """An arbitration mode as data. Ablations are the same rule with components switched off."""

    name: str
    rule: Rule
    use_similarity: bool = True
    use_confidence: bool = True
    use_magnitude: bool = True
    fixed_alpha: float = 0.5
    smooth_release: bool = True
    description: str = ""

    def __post_init__(self) -> None:
        if not 0.0 <= self.fixed_alpha <= 1.0:
            raise ArbitrationError(f"fixed_alpha must be in [0, 1], got {self.fixed_alpha}")


_MODE_LIST: Final = (
    ArbitrationMode("blendagger", Rule.BLEND, description="BlenDAgger: S, C and M (the paper)"),
    ArbitrationMode(
        "hg_dagger",
        Rule.GATE,
        smooth_release=False,
        description="HG-DAgger: the human takes all DoFs while intervening; EMA at onset",
    ),
    ArbitrationMode("teleop", Rule.HUMAN, description="pure teleoperation (alpha = 0)"),
    ArbitrationMode("autonomous", Rule.POLICY, description="policy only (alpha = 1)"),
    ArbitrationMode("fixed_alpha", Rule.FIXED, fixed_alpha=0.5, description="alpha = 0.5"),
    ArbitrationMode("without_uncertainty", Rule.BLEND, use_confidence=False),
    ArbitrationMode("without_similarity", Rule.BLEND, use_similarity=False),
    ArbitrationMode("without_magnitude", Rule.BLEND, use_magnitude=False),
    ArbitrationMode("only_uncertainty", Rule.BLEND, use_similarity=False, use_magnitude=False),
    ArbitrationMode("only_similarity", Rule.BLEND, use_confidence=False, use_magnitude=False),
    ArbitrationMode("only_magnitude", Rule.BLEND, use_similarity=False, use_confidence=False),
)

MODE_FROM_NAME: Final[dict[str, ArbitrationMode]] = {m.name: m for m in _MODE_LIST}


def mode_from_name(name: str) -> ArbitrationMode:
    """Look up a mode by name; the error lists the valid names."""
    try:
        return MODE_FROM_NAME[name]
    except KeyError:
        valid = ", ".join(sorted(MODE_FROM_NAME))
        raise ArbitrationError(f"unknown arbitration mode {name!r}; valid: {valid}") from None


@dataclass(frozen=True)
class DofGroups:
    """DoF groups over a normalised action vector ``[x, y, z, roll, pitch, yaw, gripper]``.

    ``indices`` lists the action indices of each group; ``gripper_index`` is the one action
    entry that is never blended (``None`` for an arm without gripper).
    """

    names: tuple[str, ...] = ("xy", "z", "rot")
    """Name of each DoF group."""
    indices: tuple[tuple[int, ...], ...] = ((0, 1), (2,), (3, 4, 5))
    """Action indices of each group (every index but the gripper in exactly one)."""
    action_dim: int = 7
    """Length of the action vector."""
    gripper_index: int | None = 6
    """Action index of the gripper, never blended (None: no gripper)."""
    # Derived: the group of each action index (-1 for the gripper) and a zero action.
    group_of: npt.NDArray[np.int64] = field(init=False, repr=False, compare=False)
    zeros: FloatArray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if len(self.names) != len(self.indices) or not self.indices:
            raise ArbitrationError("DofGroups needs one name per non-empty group")
        flat = [i for group in self.indices for i in group]
        if any(not group for group in self.indices):
            raise ArbitrationError("every DoF group needs at least one index")
        if len(set(flat)) != len(flat):
            raise ArbitrationError(f"DoF groups overlap: {self.indices}")
        if any(i < 0 or i >= self.action_dim for i in flat):
            raise ArbitrationError(f"group index out of range for action_dim={self.action_dim}")
        if self.gripper_index is not None and (
            not 0 <= self.gripper_index < self.action_dim or self.gripper_index in flat
        ):
            raise ArbitrationError("gripper_index must be a free index inside the action")
        # Every DoF is arbitrated in exactly one group, except the gripper (its own rule).
        free = set(range(self.action_dim)) - set(flat) - {self.gripper_index}
        if free:
            raise ArbitrationError(f"action indices {sorted(free)} are in no DoF group (and not the gripper)")
        group_of = np.full(self.action_dim, -1, dtype=np.int64)
        for row, group in enumerate(self.indices):
            group_of[list(group)] = row
        for name, value in (("group_of", group_of), ("zeros", np.zeros(self.action_dim))):
            value.setflags(write=False)
            object.__setattr__(self, name, value)

    @property
    def count(self) -> int:
        return len(self.indices)


@dataclass(frozen=True)
class ArbitrationConfig:
    """Hyperparameters of the arbitration (the paper's values by default)."""

    beta: float = 10.0  # sigmoid slope
    delta: float = 0.5  # sigmoid centre offset
    ema_lambda: float = 0.5  # weight of the previous alpha
    deadzone: float = 0.02  # group norm at or below which human input counts as zero
    groups: DofGroups = field(default_factory=DofGroups)
    """The DoF groups alpha is computed for."""
    training_target: TrainingTarget = TrainingTarget.BLENDED
    """Action recorded as the training target: blended, or human (an ablation)."""

    def __post_init__(self) -> None:
        if not math.isfinite(self.beta) or self.beta <= 0:
            raise ArbitrationError(f"beta must be a positive finite number, got {self.beta}")
        if not math.isfinite(self.delta):
            raise ArbitrationError("delta must be finite")
        if not 0.0 <= self.ema_lambda < 1.0:
            raise ArbitrationError(f"ema_lambda must be in [0, 1), got {self.ema_lambda}")
        if not 0.0 <= self.deadzone < 1.0:
            raise ArbitrationError(f"deadzone must be in [0, 1), got {self.deadzone}")


class ArbitrationState(NamedTuple):
    """What the arbitration carries from one tick to the next (a NamedTuple, like mink's task
    results: immutable and cheap to build at 30 Hz, a third of a frozen dataclass's cost)."""

    alpha: FloatArray  # (n_groups,) previous smoothed alpha

    @staticmethod
    def initial(groups: DofGroups) -> ArbitrationState:
        """Full autonomy before the first tick."""
        return ArbitrationState(alpha=np.ones(groups.count))


class ArbitrationResult(NamedTuple):
    """Everything one tick of arbitration produced, per group where it applies."""

    similarity: FloatArray  # (n_groups,) S_j
    confidence: float  # C
    magnitude: FloatArray  # (n_groups,) M_j
    alpha_target: FloatArray  # (n_groups,) alpha_tgt_j
    alpha: FloatArray  # (n_groups,) smoothed alpha_j
    intervening: BoolArray  # (n_groups,) M_j > 0 after the deadzone
    any_intervening: bool
    blended: FloatArray  # (action_dim,) the action to execute
    training_target: FloatArray  # (action_dim,) what the recorder stores as target
    state: ArbitrationState  # carry into the next tick


def sigmoid_gate(
    w: FloatArray | float, magnitude: FloatArray | float, beta: float, delta: float
) -> FloatArray:
    """The paper's f(w, M) = 1 / (1 + exp(-beta (w - M - delta))).

    Computed as (1 + tanh(x / 2)) / 2, the same function, which cannot overflow for any x.
    """
    out: FloatArray = 0.5 + 0.5 * np.tanh((0.5 * beta) * (np.subtract(w, magnitude) - delta))
    return out


def _as_vector(name: str, value: FloatArray, dim: int) -> FloatArray:
    array = np.ascontiguousarray(value, dtype=np.float64)
    if array.shape != (dim,):
        raise ArbitrationError(f"{name} must have shape ({dim},), got {array.shape}")
    return array


def arbitrate(
    human: FloatArray | None,
    policy: FloatArray,
    confidence: float,
    state: ArbitrationState,
    mode: ArbitrationMode,
    config: ArbitrationConfig,
    human_gripper_active: bool = False,
) -> ArbitrationResult:
    """One tick of arbitration.

    Args:
        human: (action_dim,) the operator's normalised command, or ``None`` for no input.
        policy: (action_dim,) the policy's normalised action for this tick.
        confidence: C = 1 - u_hat in [0, 1].
        state: the previous tick's state (``ArbitrationState.initial`` at episode start).
        mode: the arbitration mode.
        config: hyperparameters and the DoF groups.
        human_gripper_active: the operator is holding the gripper control this tick.
    """
    groups = config.groups
    dim = groups.action_dim
    r = _as_vector("policy action", policy, dim)
    h = groups.zeros if human is None else _as_vector("human action", human, dim)
    if not (isinstance(confidence, (int, float, np.floating)) and 0.0 <= confidence <= 1.0):
        raise ArbitrationError(f"confidence must be a finite number in [0, 1], got {confidence!r}")
    previous = state.alpha
    if previous.shape != (groups.count,) or previous.dtype != np.float64:
        raise ArbitrationError("arbitration state does not match the DoF groups")

    out_group = np.empty((kernel.N_GROUP_ROWS, groups.count))
    out_dim = np.empty((kernel.N_DIM_ROWS, dim))
    status = kernel.arbitrate_tick(
        h,
        r,
        np.ascontiguousarray(previous),
        groups.group_of,
        _RULE_CODE[mode.rule],
        mode.use_similarity,
        mode.use_confidence,
        mode.use_magnitude,
        mode.fixed_alpha,
        mode.smooth_release,
        float(confidence),
        config.beta,
        config.delta,
        config.ema_lambda,
        config.deadzone,
        human is not None,
        human_gripper_active,
        config.training_target is TrainingTarget.HUMAN,
        out_group,
        out_dim,
    )
    if status != kernel.OK:
        name, value = ("policy action", r) if status == kernel.POLICY_NOT_FINITE else ("human action", h)
        raise ArbitrationError(f"{name} contains NaN or inf (or values too large): {value}")
    intervening = out_group[kernel.ROW_ACTIVE] > 0.0
    alpha = out_group[kernel.ROW_ALPHA]
    return ArbitrationResult(
        similarity=out_group[kernel.ROW_SIMILARITY],
        confidence=float(confidence),
        magnitude=out_group[kernel.ROW_MAGNITUDE],
        alpha_target=out_group[kernel.ROW_ALPHA_TARGET],
        alpha=alpha,
        intervening=intervening,
        any_intervening=bool(intervening.any()),
        blended=out_dim[kernel.ROW_BLENDED],
        training_target=out_dim[kernel.ROW_TARGET],
        state=ArbitrationState(alpha=alpha),
    )


_RULE_CODE: Final = {
    Rule.BLEND: kernel.RULE_BLEND,
    Rule.FIXED: kernel.RULE_FIXED,
    Rule.GATE: kernel.RULE_GATE,
    Rule.HUMAN: kernel.RULE_HUMAN,
    Rule.POLICY: kernel.RULE_POLICY,
}
