"""Invariants that hold for any input (hypothesis)."""

import numpy as np
from hypothesis import given, settings, strategies as st

from comanip import FollowerPlanner, LeaderPlanner
from comanip.planners.compensation import direction_compensation, rotation_towards
from comanip.wire import tension, wire_vector

finite = st.floats(-1e4, 1e4, allow_nan=False, allow_infinity=False)
vec = st.tuples(finite, finite, finite).map(np.array)
force = st.tuples(*[st.floats(-400, 400, allow_nan=False)] * 3).map(np.array)


@given(vec)
def test_wire_never_pushes(d):
    f = tension(d, 69.3, 3200)
    assert float(f @ d) >= 0.0                       # along d or zero: a pull, never a push
    if np.linalg.norm(d) <= 3200:
        assert np.all(f == 0)


@given(force, force, st.floats(0, 0.5))
def test_rotation_keeps_lengths(f, fd, angle):
    R = rotation_towards(f, fd, angle)
    v = np.array([1.0, -2.0, 0.5])
    assert np.isclose(np.linalg.norm(R @ v), np.linalg.norm(v))
    if np.linalg.norm(f) > 1e-6:
        d = wire_vector(f, 69.3, 3200)
        moved = d - direction_compensation(f, R, 69.3, 3200)   # the new wire vector R d
        assert np.isclose(np.linalg.norm(moved), np.linalg.norm(d))


@settings(max_examples=40, deadline=None)
@given(st.lists(st.tuples(force, vec), min_size=1, max_size=30))
def test_leader_never_steps_more_than_x_am_and_never_nan(readings):
    leader = LeaderPlanner(goal=[400, 500, 100], stiffness=69.3, max_force=500, max_step=5)
    for f, x in readings:
        step = leader.step(f, x)
        assert np.all(np.isfinite(step))
        assert np.linalg.norm(step) <= 5 + 1e-9


@settings(max_examples=40, deadline=None)
@given(st.lists(st.tuples(force, vec), min_size=1, max_size=30))
def test_follower_never_nan_never_beyond_its_step(readings):
    follower = FollowerPlanner(desired_force=[70, 50, 30], stiffness=69.3, natural_length=3200,
                               max_force=500, max_step=10)
    for f, x in readings:
        step = follower.step(f, x)
        assert np.all(np.isfinite(step))
        assert np.linalg.norm(step) <= 10 + 1e-9
