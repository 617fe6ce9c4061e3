"""The planners: each knows only what its own arm knows.

``LeaderPlanner`` (eqs. 2-4, 22-24, 26-27), ``FollowerPlanner`` (eqs. 5-21, 25,
28-31) and ``CompensationFollower`` (the comparative method of Sec. IV). They
share no object and no module state, and none imports the bench.
"""

from comanip.planners._inputs import PlannerInputError
from comanip.planners.follower import CompensationFollower, FollowerDiagnostics, FollowerPlanner
from comanip.planners.leader import LeaderDiagnostics, LeaderPlanner
from comanip.planners.params import FollowerParams, LeaderParams, PlannerParams, load_params

__all__ = ["LeaderPlanner", "FollowerPlanner", "CompensationFollower", "LeaderDiagnostics",
           "FollowerDiagnostics", "LeaderParams", "FollowerParams", "PlannerParams", "load_params",
           "PlannerInputError"]
