"""The simulated bench: the wire, the force sensors and the stages.

The bench holds the true state. Each planner is handed only its own sensor's
reading and its own stage's read-back position, never the other arm's.
"""

from comanip.bench.sensor import ForceSensor
from comanip.bench.stage import SimStage
from comanip.bench.wire import Wire

__all__ = ["Wire", "ForceSensor", "SimStage"]
