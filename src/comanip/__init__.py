"""comanip: coordinated motion planning of independent manipulators that share no communication.

A leader that knows only its goal and a follower that knows only the desired
force carry a thin elastic wire, each reading only its own force sensor.

>>> from comanip import LeaderPlanner, FollowerPlanner
>>> leader = LeaderPlanner(goal=[400, 500, 100], stiffness=69.3, max_force=500, max_step=5)
"""

from comanip.planners import (CompensationFollower, FollowerPlanner, LeaderPlanner, PlannerInputError,
                              load_params)

__version__ = "0.1.0"
__all__ = ["LeaderPlanner", "FollowerPlanner", "CompensationFollower", "PlannerInputError",
           "load_params", "__version__"]
