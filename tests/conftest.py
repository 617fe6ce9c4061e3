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

import pytest
from hypothesis import settings

settings.register_profile("comanip", parent=settings.default, deadline=None)   # the profile in force
settings.load_profile("comanip")


@pytest.fixture(scope="session", autouse=True)
def compiled_engine():
    from comanip.episode import warm_up
    warm_up()
    yield
