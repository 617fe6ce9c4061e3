"""Serial arms of revolute joints: forward kinematics, the geometric Jacobian and a
damped-least-squares differential IK step (:mod:`comanip.arms.kinematics`, compiled), and the
bundled models of a Universal Robots UR5e and a Franka Emika Panda (:mod:`comanip.arms.models`).

``load_arm("ur5e")`` gives an :class:`Arm`: ``arm.joint_limits`` (n x 2, rad), ``arm.fk(q)``
(the tool's 4x4 pose in the base frame, m), ``arm.jacobian(q)`` (6 x n, linear rows first, m/rad)
and ``arm.ik_step(q, dx)``. docs/arms.md says how an arm carries a wire on the bench.
"""

from comanip.arms.models import ARM_MODELS, Arm, ArmInputError, IKStep, arm_model, arm_names, load_arm

__all__ = ["load_arm", "Arm", "IKStep", "ArmInputError", "arm_model", "arm_names", "ARM_MODELS"]
