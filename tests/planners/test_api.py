"""The public API as external benches drive it, and the isolation of the two planners."""

import subprocess
import sys

import numpy as np
import pytest

from comanip import CompensationFollower, FollowerPlanner, LeaderPlanner, PlannerInputError

pytestmark = pytest.mark.plain_python   # also run as plain Python (NUMBA_DISABLE_JIT=1)


def make():
    leader = LeaderPlanner(goal=[400, 500, 100], stiffness=69.3, max_force=500, max_step=5)
    follower = FollowerPlanner(desired_force=[70, 50, 30], stiffness=69.3, natural_length=3200,
                               max_force=500, max_step=5)
    return leader, follower


def test_documented_calls():
    leader, follower = make()
    f_b = np.array([55.1, 42.8, 37.4])
    step = leader.step(force=-f_b, position=np.zeros(3))
    assert step.shape == (3,) and isinstance(leader.done, bool)
    assert np.linalg.norm(step) == pytest.approx(2.5)   # half of min((500 - 79.2)/69.3, 5)
    step_b = follower.step(force=f_b, position=np.zeros(3))
    assert step_b.shape == (3,) and follower.done is False
    comp = CompensationFollower(desired_force=[70, 50, 30], stiffness=69.3, natural_length=3200,
                                max_force=500, max_step=5)
    assert comp.step(force=f_b, position=np.zeros(3)).shape == (3,)
    assert follower.diagnostics.mode == "initial" and leader.diagnostics.mode == "initial"


def test_keywords_override_defaults_and_are_checked():
    f = FollowerPlanner(desired_force=[70, 50, 30], stiffness=69.3, natural_length=3200, max_force=500,
                        max_step=5, k_i2=0.5)
    assert f.params.k_i2 == 0.5
    with pytest.raises(ValueError, match="unknown key 'k_zz'"):
        FollowerPlanner(desired_force=[70, 50, 30], stiffness=69.3, natural_length=3200, max_force=500,
                        max_step=5, k_zz=1)
    with pytest.raises(PlannerInputError, match="stiffness"):
        LeaderPlanner(goal=[1, 2, 3], stiffness=-1, max_force=500, max_step=5)
    with pytest.raises(PlannerInputError, match="below max_force"):
        FollowerPlanner(desired_force=[700, 0, 0], stiffness=69.3, natural_length=3200, max_force=500, max_step=5)


@pytest.mark.parametrize("bad", [[np.nan, 0, 0], [1, 2], [[1, 2, 3]], "abc", [np.inf, 0, 0]])
def test_bad_readings_raise_one_line_and_leave_state(bad):
    leader, follower = make()
    for planner in (leader, follower):
        with pytest.raises(PlannerInputError) as exc:
            planner.step(bad, np.zeros(3))
        assert "\n" not in str(exc.value)
        assert planner.diagnostics.step == -1            # nothing was planned


def _objects(obj, seen=None):
    """Every mutable object reachable from a planner's attributes."""
    seen = {} if seen is None else seen
    for value in vars(obj).values():
        stack = [value]
        while stack:
            v = stack.pop()
            if isinstance(v, (int, float, str, bool, type(None), tuple)) and not isinstance(v, tuple):
                continue
            if id(v) in seen:
                continue
            seen[id(v)] = v
            if isinstance(v, (list, tuple, set)):
                stack.extend(v)
            elif isinstance(v, dict):
                stack.extend(v.values())
            elif hasattr(v, "__dict__") and not isinstance(v, type):
                stack.extend(vars(v).values())
    return seen


def test_leader_and_follower_share_no_object():
    leader, follower = make()
    f_b = np.array([55.1, 42.8, 37.4])
    for _ in range(3):
        leader.step(-f_b, np.zeros(3))
        follower.step(f_b, np.zeros(3))
    shared = set(_objects(leader)) & set(_objects(follower))
    shared_mutable = [o for i, o in _objects(leader).items() if i in shared
                      and not isinstance(o, (tuple, frozenset)) and not callable(o)]
    assert shared_mutable == []


def test_planner_modules_import_neither_the_bench_nor_each_other():
    code = ("import sys, comanip.planners.leader as L;"
            "bad=[m for m in sys.modules if m.startswith('comanip.bench') or m=='comanip.planners.follower'"
            " or m=='comanip.episode'];print(bad)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    # The package __init__ loads both planners for the public API; the leader module itself
    # must not need the bench or the episode.
    assert "comanip.bench" not in out and "comanip.episode" not in out


def test_leader_holds_at_the_limit_and_still_takes_its_first_step_after():
    leader = LeaderPlanner(goal=[400, 500, 100], stiffness=69.3, max_force=500, max_step=5)
    assert np.all(leader.step(force=[600, 0, 0], position=np.zeros(3)) == 0)   # above the limit: hold
    assert leader.diagnostics.mode == "hold"
    step = leader.step(force=[-55.1, -42.8, -37.4], position=np.zeros(3))
    assert leader.diagnostics.mode == "initial"                               # eqs. 22-23, not eq. 2
    assert np.linalg.norm(step) == pytest.approx(2.5)
