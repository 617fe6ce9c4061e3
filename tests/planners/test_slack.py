"""The follower's recovery from a slack wire (eqs. 28-31), driven through its public step."""

import numpy as np
import pytest

from comanip import FollowerPlanner
from comanip.wire import tension

pytestmark = pytest.mark.plain_python   # also run as plain Python (NUMBA_DISABLE_JIT=1)


def follower():
    return FollowerPlanner(desired_force=[80, 0, 0], stiffness=69.3, natural_length=3200, max_force=500,
                           max_step=10, initial_confidence=1.0)


def tracked(leader_step, steps=3):
    """A follower that has tracked a leader moving by ``leader_step`` (um) a step for ``steps``
    steps after the start; returns it, its position (um) and the last force it read (mN)."""
    f = follower()
    x_b = np.zeros(3)
    d = np.array([3200 + 80 / 69.3, 0, 0])
    f.step(tension(d, 69.3, 3200), x_b)                    # start: compensation only
    x_b = x_b + f.diagnostics.step_um
    for _ in range(steps):
        d = d + np.asarray(leader_step, float) - f.diagnostics.step_um
        last = tension(d, 69.3, 3200)
        x_b = x_b + f.step(last, x_b)
    return f, x_b, last


def test_sideways_leader_then_slack_uses_eq31_then_backs_away_along_the_wire():
    f, x_b, last = tracked([0, 4.0, 0])                    # the leader moves 4 um sideways a step
    assert f.diagnostics.following[1] > 1.0                # it follows sideways
    f.step(np.zeros(3), x_b)                               # the wire goes slack
    assert f.diagnostics.mode == "slack" and f.diagnostics.slack_rule == "eq31"
    repeat = f.step(np.zeros(3), x_b)                      # still slack: back away along the wire
    assert f.diagnostics.slack_rule == "repeat"
    assert np.allclose(repeat, -last / np.linalg.norm(last) * 1.0)      # slack_repeat_step = 1 um


def test_slack_along_the_wire_repeats_eq30_step():
    f, x_b, _ = tracked([3.0, 0, 0])                       # the leader moves 3 um along the wire
    first = f.step(np.zeros(3), x_b)
    assert f.diagnostics.slack_rule == "eq30" and first[0] < 0          # steps back along the line
    again = f.step(np.zeros(3), x_b)
    assert np.allclose(again / np.linalg.norm(again), first / np.linalg.norm(first))


def test_eq30_step_nearly_across_the_wire_is_not_repeated_across_it():
    # the following motion ran almost perpendicular to the wire: eq. 30's step is short and
    # sideways, and repeating it would barely lengthen the wire; the repeats back away along it
    f, x_b, last = tracked([0.3, 4.0, 0])                  # the leader: mostly sideways, a little along
    first = f.step(np.zeros(3), x_b)
    away = -last / np.linalg.norm(last)
    assert f.diagnostics.slack_rule == "eq30"
    assert first @ away / np.linalg.norm(first) < 0.5       # eq. 30 itself: mostly sideways
    again = f.step(np.zeros(3), x_b)
    assert f.diagnostics.slack_rule == "repeat"
    assert np.allclose(again, away * np.linalg.norm(again)) and np.linalg.norm(again) > 0


def test_paper_seed_218_recovers_from_its_slack_wire():
    # seed 218 once stayed slack from step 139 to the end: eq. 30's sideways step, repeated
    from comanip.episode import run_episode
    m = run_episode("paper", seed=218).metrics
    assert m["success"] == 1.0 and m["final_force_error_mN"] < 10.0


def test_no_step_on_a_slack_wire_exceeds_max_step():
    """The slack rules' repeat length is capped by the follower's own step limit."""
    f = FollowerPlanner([70, 50, 30], 69.3, 3200, 500, 0.5)
    assert np.linalg.norm(f.step([0, 0, 0], [0, 0, 0])) <= 0.5 + 1e-12      # a slack start: retreat
    assert np.linalg.norm(f.step([0, 0, 0], [0, 0, 0])) <= 0.5 + 1e-12      # its repeat
    g = FollowerPlanner([80, 0, 0], 69.3, 3200, 500, 10, slack_repeat_step=50.0)
    for _ in range(3):
        assert np.linalg.norm(g.step([0, 0, 0], [0, 0, 0])) <= 10 + 1e-12
    h, x_b, _ = tracked([-3.0, 0, 0])                     # taut, then slack: eq. 30, then its repeats
    for _ in range(3):
        assert np.linalg.norm(h.step([0, 0, 0], x_b)) <= h.max_step + 1e-12
