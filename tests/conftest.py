"""The compiled engine is compiled (or loaded from its cache) once, before the first test.

A fresh checkout has no cache: the first use of the kernels compiles them, which takes tens
of seconds. Done here, up front, so that no test's own timing (an agent's first cycle, a
timeout) includes it; what the tests measure is then the code, not the compiler.

Hypothesis runs without its per-example deadline: a deadline is a wall-clock time, and on a
loaded two-core machine a first example that compiles or waits for the CPU exceeds it. The
profile extends the one Hypothesis chose: on a CI machine (``CI`` set) that is its ``ci``
profile, which derandomizes, so a CI run draws the same examples every time and a failure
there is one anybody can rerun; elsewhere the examples are new each run.
"""

import numpy as np
import pytest
from hypothesis import settings

settings.register_profile("comanip", parent=settings.get_profile(settings.get_current_profile_name()),
                          deadline=None)
settings.load_profile("comanip")


@pytest.fixture(scope="session", autouse=True)
def compiled_engine():
    from comanip.cycle import cycle
    from comanip.episode import episode_loop, make_guard, make_planners, run_episode
    from comanip.scenarios import load_scenario
    for guard in (False, True):
        run_episode("paper", "robust", max_steps=20, guard=guard)
    loop = episode_loop("paper", max_steps=3, guard=True, external_follower=True)   # the follower played outside
    try:
        observation = next(loop)
        while True:
            observation = loop.send(np.zeros(3))
    except StopIteration:
        pass
    scenario = load_scenario("paper")
    for role, planner in zip(("leader", "follower"), make_planners(scenario, "robust")):
        force = np.asarray(scenario.follower.initial_force_mN, float) * (-1.0 if role == "leader" else 1.0)
        planner.step(force, np.zeros(3))
        guard = make_guard(role, scenario)
        guard.check_reading(force, 1)
        guard.filter(np.zeros(3), force, 1, np.zeros(3))
        cycle(planner, guard, force, 2, np.zeros(3))
    yield
