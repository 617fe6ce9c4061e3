"""Moves on a stage's grid (planners/grid.py) against values worked by hand."""

import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from comanip.planners.grid import ACROSS_WEIGHT, grid_move

pytestmark = pytest.mark.plain_python


def test_grid_move_keeps_the_length_along_the_wire_where_rounding_would_not():
    u = (1 / math.sqrt(2), 1 / math.sqrt(2), 0.0)
    step = (0.3, 0.4, 0.0)                      # 0.495 um along u
    # The stage's own rounding, (0.5, 0.5, 0), adds 0.707 along u: 0.212 um too much. Of the moves
    # adding 0.354 (0.141 short), (0, 0.5, 0) errs 0.316 um in all against (0.5, 0, 0)'s 0.447.
    assert grid_move(step, u, 0.5, 10.0) == pytest.approx((0.0, 0.5, 0.0))
    assert abs(0.5 / math.sqrt(2) - 0.7 / math.sqrt(2)) == pytest.approx(0.141, abs=1e-3)
    assert ACROSS_WEIGHT * 0.316 < 0.212 - 0.141   # why the along error decides


def test_grid_move_on_a_continuous_stage_and_for_no_move():
    assert grid_move((0.3, 0.4, 0.1), (1.0, 0.0, 0.0), 0.0, 10.0) == (0.3, 0.4, 0.1)
    assert grid_move((0.0, 0.0, 0.0), (1.0, 0.0, 0.0), 0.5, 10.0) == (0.0, 0.0, 0.0)


@settings(max_examples=200, deadline=None)
@given(st.tuples(*[st.floats(-6, 6)] * 3), st.tuples(*[st.floats(-1, 1)] * 3), st.sampled_from([0.05, 0.5, 1.0]))
def test_grid_move_is_whole_stage_steps_within_max_step_and_no_worse_along_than_rounding(step, direction, q):
    n = np.linalg.norm(direction)
    if n < 1e-3:
        return
    u = tuple(np.asarray(direction) / n)
    move = np.array(grid_move(step, u, q, 5.0))
    np.testing.assert_allclose(move / q, np.round(move / q), atol=1e-9)
    assert np.linalg.norm(move) <= 5.0 + 1e-9
    rounded = q * np.round(np.asarray(step) / q)
    if np.linalg.norm(rounded) <= 5.0:
        # the rounding is the nearest grid point: a cheaper move errs less along the wire too
        assert abs((move - step) @ u) <= abs((rounded - step) @ u) + 1e-12
