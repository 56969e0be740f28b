"""The arbitration function: hand-computed cases from the paper's equations, and invariants."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from server.core.arbitration import (
    MODE_FROM_NAME,
    ArbitrationConfig,
    ArbitrationError,
    ArbitrationMode,
    ArbitrationState,
    DofGroups,
    Rule,
    TrainingTarget,
    arbitrate,
    mode_from_name,
    sigmoid_gate,
)

CONFIG = ArbitrationConfig(deadzone=0.0)
BLEND = MODE_FROM_NAME["blendagger"]
XY, Z, ROT = 0, 1, 2


def sig(x: float) -> float:
    return 1.0 / (1.0 + math.exp(-x))


def action(xy=(0.0, 0.0), z=0.0, rot=(0.0, 0.0, 0.0), gripper=0.0) -> np.ndarray:
    return np.array([*xy, z, *rot, gripper], dtype=float)


def first_tick(human, policy, confidence=1.0, mode=BLEND, config=CONFIG, **kw):
    return arbitrate(human, policy, confidence, ArbitrationState.initial(config.groups), mode, config, **kw)


# ----------------------------------------------------------------- hand-computed cases


def test_identical_directions_half_magnitude():
    # S = 1, M = 0.5, C = 1: f(S, M) = f(C, M) = sig(10 (1 - 0.5 - 0.5)) = 0.5.
    h = action(xy=(0.3, 0.4))  # |h| = 0.5
    r = action(xy=(0.6, 0.8))
    out = first_tick(h, r)
    assert out.similarity[XY] == pytest.approx(1.0)
    assert out.magnitude[XY] == pytest.approx(0.5)
    assert out.alpha_target[XY] == pytest.approx(0.25)
    # EMA from alpha_prev = 1: 0.5 * 1 + 0.5 * 0.25.
    assert out.alpha[XY] == pytest.approx(0.625)
    expected_xy = (1 - 0.625) * np.array([0.3, 0.4]) + 0.625 * np.array([0.6, 0.8])
    np.testing.assert_allclose(out.blended[:2], expected_xy)
    assert out.intervening.tolist() == [True, False, False]
    assert out.alpha_target[Z] == 1.0 and out.alpha_target[ROT] == 1.0


def test_opposite_directions():
    h = action(xy=(0.5, 0.0))
    r = action(xy=(-0.5, 0.0))
    out = first_tick(h, r)
    assert out.similarity[XY] == pytest.approx(-1.0)
    # f(S, M) = sig(10 (-1 - 0.5 - 0.5)) = sig(-20); f(C, M) = sig(10 (1 - 1)) = 0.5.
    assert out.alpha_target[XY] == pytest.approx(sig(-20) * 0.5, rel=1e-9)


def test_orthogonal_directions():
    h = action(xy=(0.5, 0.0))
    r = action(xy=(0.0, 0.7))
    out = first_tick(h, r)
    assert out.similarity[XY] == pytest.approx(0.0, abs=1e-12)
    assert out.alpha_target[XY] == pytest.approx(sig(-10) * 0.5, rel=1e-9)


def test_zero_human_input_passes_the_policy_through():
    r = action(xy=(0.2, -0.1), z=0.4, rot=(0.1, 0.0, -0.3), gripper=1.0)
    out = first_tick(None, r)
    np.testing.assert_array_equal(out.alpha, np.ones(3))
    np.testing.assert_allclose(out.blended, r)
    assert not out.any_intervening
    zero = first_tick(np.zeros(7), r)
    np.testing.assert_allclose(zero.blended, r)


def test_full_magnitude_input():
    # |h| = 1 -> M = 1: f(1, 1) = sig(10 (1 - 1 - 0.5)) = sig(-5) for both factors.
    h = action(z=1.0)
    r = action(z=0.3)
    out = first_tick(h, r)
    assert out.magnitude[Z] == 1.0
    assert out.alpha_target[Z] == pytest.approx(sig(-5) ** 2)


def test_magnitude_saturates_at_one():
    h = action(xy=(1.0, 1.0))  # |h| = sqrt(2) -> M = 1
    out = first_tick(h, action(xy=(1.0, 1.0)))
    assert out.magnitude[XY] == 1.0


def test_low_confidence():
    h = action(z=0.2)
    r = action(z=0.5)
    out = first_tick(h, r, confidence=0.0)
    # f(S=1, 0.2) = sig(3); f(C=0, 0.2) = sig(-7).
    assert out.alpha_target[Z] == pytest.approx(sig(3) * sig(-7))


def test_policy_zero_with_human_input_uses_neutral_similarity():
    out = first_tick(action(z=0.4), action())
    assert out.similarity[Z] == 0.0
    assert out.intervening[Z]


def test_deadzone_zeroes_small_input():
    config = ArbitrationConfig(deadzone=0.05)
    out = first_tick(action(xy=(0.03, 0.0), z=0.2), action(xy=(0.5, 0.5)), config=config)
    assert out.intervening.tolist() == [False, True, False]
    assert out.alpha[XY] == 1.0
    np.testing.assert_allclose(out.blended[:2], [0.5, 0.5])


@pytest.mark.parametrize(
    ("name", "expected"),
    [
        # S = 1, C = 0.8, M = 0.5 on the z group.
        ("without_uncertainty", sig(0.0)),  # f(S, M)
        ("without_similarity", sig(10 * (0.8 - 1.0))),  # f(C, M)
        ("without_magnitude", sig(5.0) * sig(10 * 0.3)),  # f(S, 0) f(C, 0)
        ("only_uncertainty", sig(10 * 0.3)),  # f(C, 0)
        ("only_similarity", sig(5.0)),  # f(S, 0)
        ("only_magnitude", sig(0.0)),  # f(1, M)
        ("fixed_alpha", 0.5),
        ("blendagger", sig(0.0) * sig(10 * (0.8 - 1.0))),
    ],
)
def test_ablation_targets(name, expected):
    out = first_tick(action(z=0.5), action(z=0.9), confidence=0.8, mode=mode_from_name(name))
    assert out.alpha_target[Z] == pytest.approx(expected)
    assert out.alpha_target[XY] == 1.0


def test_teleop_and_autonomous():
    h = action(xy=(0.1, 0.2), z=-0.3, rot=(0.0, 0.1, 0.0), gripper=1.0)
    r = action(xy=(-0.4, 0.0), z=0.2, rot=(0.2, 0.0, 0.0), gripper=-1.0)
    teleop = first_tick(h, r, mode=mode_from_name("teleop"))
    np.testing.assert_allclose(teleop.blended, h)
    auto = first_tick(h, r, mode=mode_from_name("autonomous"))
    np.testing.assert_allclose(auto.blended, r)


def test_gripper_rule():
    h = action(z=0.5, gripper=1.0)
    r = action(z=0.5, gripper=-1.0)
    assert first_tick(h, r).blended[6] == -1.0  # not pressed: the policy's gripper
    assert first_tick(h, r, human_gripper_active=True).blended[6] == 1.0
    assert first_tick(h, r, mode=mode_from_name("hg_dagger")).blended[6] == 1.0  # gated: human


def test_human_action_training_target():
    config = ArbitrationConfig(deadzone=0.0, training_target=TrainingTarget.HUMAN)
    h = action(z=0.5)
    r = action(xy=(0.3, 0.0), z=0.9)
    out = first_tick(h, r, config=config)
    assert out.training_target[2] == 0.5  # the human's command in the group they control
    assert out.training_target[0] == pytest.approx(out.blended[0])  # executed elsewhere
    assert out.blended[2] != 0.5


def test_unknown_mode_lists_valid_names():
    with pytest.raises(ArbitrationError, match="blendagger"):
        mode_from_name("nope")


@pytest.mark.parametrize(
    "bad",
    [
        np.array([np.nan, 0, 0, 0, 0, 0, 0]),
        np.array([np.inf, 0, 0, 0, 0, 0, 0]),
        np.zeros(6),
        np.zeros((7, 1)),
    ],
)
def test_refuses_bad_vectors(bad):
    with pytest.raises(ArbitrationError):
        first_tick(bad, np.zeros(7))
    with pytest.raises(ArbitrationError):
        first_tick(np.zeros(7), bad)


@pytest.mark.parametrize("bad", [float("nan"), -0.1, 1.5, float("inf")])
def test_refuses_bad_confidence(bad):
    with pytest.raises(ArbitrationError):
        first_tick(np.zeros(7), np.zeros(7), confidence=bad)


def test_bad_config_refused():
    with pytest.raises(ArbitrationError):
        ArbitrationConfig(ema_lambda=1.0)
    with pytest.raises(ArbitrationError):
        DofGroups(indices=((0, 1), (1, 2)), names=("a", "b"))
    with pytest.raises(ArbitrationError):
        ArbitrationMode("x", Rule.FIXED, fixed_alpha=2.0)


def test_every_dof_needs_a_group():
    with pytest.raises(ArbitrationError, match="no DoF group"):
        DofGroups(names=("xy",), indices=((0, 1),))


def test_read_only_and_list_inputs_are_accepted():
    # Frames decoded from msgpack are read-only views; plain lists come from JSON clients.
    r = np.frombuffer(action(xy=(0.6, 0.8)).tobytes())
    assert not r.flags.writeable
    out = first_tick([0.3, 0.4, 0, 0, 0, 0, 0], r)
    assert out.alpha_target[XY] == pytest.approx(0.25)


def test_results_do_not_alias_between_ticks():
    state = ArbitrationState.initial(CONFIG.groups)
    first = arbitrate(action(xy=(0.5, 0.0)), action(xy=(0.5, 0.0)), 1.0, state, BLEND, CONFIG)
    kept = first.alpha.copy(), first.blended.copy()
    arbitrate(action(xy=(-0.5, 0.0)), action(xy=(0.5, 0.0)), 1.0, first.state, BLEND, CONFIG)
    np.testing.assert_array_equal(first.alpha, kept[0])
    np.testing.assert_array_equal(first.blended, kept[1])


def test_custom_groups():
    groups = DofGroups(names=("trans", "rot"), indices=((0, 1, 2), (3, 4, 5)))
    config = ArbitrationConfig(deadzone=0.0, groups=groups)
    out = first_tick(action(z=0.5), action(z=0.5), config=config)
    assert out.alpha.shape == (2,)
    assert out.intervening.tolist() == [True, False]


# ------------------------------------------------------------------------- invariants

unit = st.floats(min_value=-1.0, max_value=1.0, allow_nan=False)
vec7 = st.lists(unit, min_size=7, max_size=7).map(np.array)
conf = st.floats(min_value=0.0, max_value=1.0)
modes = st.sampled_from(sorted(MODE_FROM_NAME))


@settings(max_examples=300, deadline=None)
@given(h=vec7, r=vec7, c=conf, mode=modes, prev=st.lists(conf, min_size=3, max_size=3))
def test_alpha_in_unit_interval_and_blend_between(h, r, c, mode, prev):
    state = ArbitrationState(alpha=np.array(prev))
    out = arbitrate(h, r, c, state, mode_from_name(mode), CONFIG)
    for values in (out.alpha, out.alpha_target):
        assert np.all(values >= 0.0) and np.all(values <= 1.0)
    assert np.all(out.similarity >= -1.0) and np.all(out.similarity <= 1.0)
    lo, hi = np.minimum(h, r)[:6], np.maximum(h, r)[:6]
    assert np.all(out.blended[:6] >= lo - 1e-12) and np.all(out.blended[:6] <= hi + 1e-12)


@settings(max_examples=200, deadline=None)
@given(h=vec7, r=vec7, c=conf)
def test_alpha_extremes_pass_policy_and_human(h, r, c):
    ones = ArbitrationState(alpha=np.ones(3))
    auto = arbitrate(h, r, c, ones, mode_from_name("autonomous"), CONFIG)
    np.testing.assert_allclose(auto.blended[:6], r[:6], atol=1e-12)
    tele = arbitrate(h, r, c, ones, mode_from_name("teleop"), CONFIG)
    np.testing.assert_allclose(tele.blended[:6], h[:6], atol=1e-12)  # deadzone aside


def _target_xy(h_xy, r_xy, c, mode=BLEND):
    return first_tick(action(xy=h_xy), action(xy=r_xy), confidence=c, mode=mode).alpha_target[XY]


@settings(max_examples=200, deadline=None)
@given(
    angles=st.lists(st.floats(0.0, math.pi), min_size=2, max_size=2),
    m=st.floats(0.05, 1.0),
    c=conf,
    mode=st.sampled_from(["blendagger", "without_uncertainty", "without_magnitude", "only_similarity"]),
)
def test_alpha_target_non_decreasing_in_similarity(angles, m, c, mode):
    near, far = sorted(angles)  # smaller angle = higher similarity
    r = (0.5, 0.0)
    t_near = _target_xy((m * math.cos(near), m * math.sin(near)), r, c, mode_from_name(mode))
    t_far = _target_xy((m * math.cos(far), m * math.sin(far)), r, c, mode_from_name(mode))
    assert t_near >= t_far - 1e-12


@settings(max_examples=200, deadline=None)
@given(cs=st.lists(conf, min_size=2, max_size=2), hx=st.floats(-1, 1).filter(lambda v: abs(v) > 0.01))
def test_alpha_target_non_decreasing_in_confidence(cs, hx):
    lo, hi = sorted(cs)
    assert _target_xy((hx, 0.0), (0.3, 0.4), hi) >= _target_xy((hx, 0.0), (0.3, 0.4), lo) - 1e-12


@settings(max_examples=200, deadline=None)
@given(
    ms=st.lists(st.floats(0.01, 1.5), min_size=2, max_size=2),
    theta=st.floats(0.0, 2 * math.pi),
    c=conf,
    mode=modes,
)
def test_alpha_target_non_increasing_in_magnitude(ms, theta, c, mode):
    small, large = sorted(ms)
    direction = (math.cos(theta), math.sin(theta))
    m = mode_from_name(mode)
    t_small = _target_xy((small * direction[0], small * direction[1]), (0.2, -0.6), c, m)
    t_large = _target_xy((large * direction[0], large * direction[1]), (0.2, -0.6), c, m)
    assert t_large <= t_small + 1e-12


@settings(max_examples=100, deadline=None)
@given(z=st.floats(0.05, 1.0), c=conf, n=st.integers(1, 12))
def test_ema_step_response(z, c, n):
    state = ArbitrationState.initial(CONFIG.groups)
    h, r = action(z=z), action(z=0.7)
    for _ in range(n):
        out = arbitrate(h, r, c, state, BLEND, CONFIG)
        state = out.state
    target = out.alpha_target[Z]
    assert out.alpha[Z] == pytest.approx(target + (1.0 - target) * 0.5**n, abs=1e-12)


@settings(max_examples=100, deadline=None)
@given(prev=st.lists(conf, min_size=3, max_size=3), z=st.floats(0.1, 1.0), mode=modes)
def test_untouched_groups_return_to_one(prev, z, mode):
    m = mode_from_name(mode)
    if m.rule in (Rule.GATE, Rule.HUMAN):
        return  # these take every group by design
    state = ArbitrationState(alpha=np.array(prev))
    for _ in range(40):
        out = arbitrate(action(z=z), action(xy=(0.3, 0.3), z=0.1), 0.9, state, m, CONFIG)
        state = out.state
    assert out.alpha[XY] == pytest.approx(1.0, abs=1e-9)
    assert out.alpha[ROT] == pytest.approx(1.0, abs=1e-9)


def test_hg_dagger_takes_all_groups_and_hands_back_at_once():
    hg = mode_from_name("hg_dagger")
    state = ArbitrationState.initial(CONFIG.groups)
    alphas = []
    for _ in range(30):
        out = arbitrate(action(z=0.4), action(xy=(0.5, 0.0)), 1.0, state, hg, CONFIG)
        state = out.state
        alphas.append(out.alpha.copy())
    assert alphas[0] == pytest.approx([0.5, 0.5, 0.5])  # EMA at the onset
    np.testing.assert_allclose(alphas[-1], 0.0, atol=1e-8)
    np.testing.assert_allclose(out.blended[:6], action(z=0.4)[:6], atol=1e-8)
    released = arbitrate(None, action(xy=(0.5, 0.0)), 1.0, state, hg, CONFIG)
    np.testing.assert_array_equal(released.alpha, np.ones(3))


def test_sigmoid_gate_extremes_do_not_overflow():
    with np.errstate(all="raise"):
        assert sigmoid_gate(-1e6, np.array([0.0]), 10.0, 0.5)[0] == 0.0
        assert sigmoid_gate(1e6, np.array([0.0]), 10.0, 0.5)[0] == 1.0


@given(h=vec7, r=vec7, c=conf)
def test_compiled_kernel_matches_the_numpy_reference_formula(h, r, c):
    # The kernel (server.core.arbitration_kernel) against sigmoid_gate, the readable numpy form of
    # f(w, M): alpha_tgt = f(S, M) f(C, M) on every group the human is actively controlling.
    cfg = ArbitrationConfig(deadzone=0.0)
    out = first_tick(np.array(h), np.array(r), c, config=cfg)
    gate_s = sigmoid_gate(out.similarity, out.magnitude, cfg.beta, cfg.delta)
    gate_c = sigmoid_gate(np.full(3, c), out.magnitude, cfg.beta, cfg.delta)
    expected = np.where(out.intervening, gate_s * gate_c, 1.0)
    np.testing.assert_allclose(out.alpha_target, expected, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(out.alpha, 0.5 * 1.0 + 0.5 * expected, rtol=1e-12, atol=1e-12)
