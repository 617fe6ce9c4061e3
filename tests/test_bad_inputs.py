"""Bad input to any planner or the guard: a clear error or a zero increment, never NaN, never a jump."""

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from comanip.planners import FollowerPlanner, LeaderPlanner, PlannerInputError
from comanip.planners.guard import SafetyGuard

K, L0 = 69.3, 3200.0
F = np.array([55.1, 42.8, 37.4])

bad_float = st.sampled_from([np.nan, np.inf, -np.inf, 1e308, -1e308])
anything = st.one_of(
    st.lists(st.floats(allow_nan=True, allow_infinity=True), min_size=0, max_size=5),
    st.lists(bad_float, min_size=3, max_size=3),
    st.none(), st.text(max_size=3), st.floats(allow_nan=True))


def planners():
    return [LeaderPlanner([400, 500, 100], K, 500, 5, method=m) for m in ("paper", "robust")] + \
           [FollowerPlanner([70, 50, 30], K, L0, 500, 10, method=m) for m in ("paper", "robust")]


@settings(max_examples=60, deadline=None)
@given(force=anything, position=anything)
def test_planners_refuse_or_step_finitely(force, position):
    for p in planners():
        try:
            out = p.step(force, position)
        except PlannerInputError as exc:
            assert str(exc) and "\n" not in str(exc)
            continue
        assert out.shape == (3,) and np.isfinite(out).all() and np.linalg.norm(out) <= 10 + 1e-9


@settings(max_examples=40, deadline=None)
@given(big=st.floats(min_value=1e3, max_value=1e12), sign=st.sampled_from([-1.0, 1.0]))
def test_huge_forces_give_bounded_steps(big, sign):
    for p in planners():
        try:
            out = p.step(sign * big * F / np.linalg.norm(F), np.zeros(3))
        except PlannerInputError:
            continue
        assert np.isfinite(out).all() and np.linalg.norm(out) <= 10 + 1e-9


@settings(max_examples=60, deadline=None)
@given(step=anything, force=anything)
def test_guard_never_returns_nan_or_jump(step, force):
    g = SafetyGuard(K, L0, 500, max_step_um=5.0)
    out = g.filter(step, force)
    assert out.shape == (3,) and np.isfinite(out).all() and np.linalg.norm(out) <= 5.0 + 1e-9


@pytest.mark.parametrize("value", [0.0, -1.0, np.nan, np.inf, "x", None])
def test_bad_planner_parameters(value):
    with pytest.raises((PlannerInputError, ValueError)):
        FollowerPlanner([70, 50, 30], value, L0, 500, 10)
    with pytest.raises((PlannerInputError, ValueError)):
        LeaderPlanner([400, 500, 100], K, value, 5)
    with pytest.raises((PlannerInputError, ValueError)):
        SafetyGuard(K, L0, value)
    if value is not None and not isinstance(value, str):
        with pytest.raises(ValueError):
            FollowerPlanner([70, 50, 30], K, L0, 500, 10, method="robust", force_noise=value)


@pytest.mark.parametrize("shape", [(2,), (4,), (3, 1), ()])
def test_wrong_shapes(shape):
    for p in planners():
        with pytest.raises(PlannerInputError, match="shape"):
            p.step(np.ones(shape), np.zeros(3))
