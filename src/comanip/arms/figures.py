"""Figures of an episode whose ends are carried by arms: the joints over the steps, and a 3-D view
of both ends and the wire at a few instants. (The paper's figures, :mod:`comanip.figures`, draw
arm runs as they draw any.) Units: rad, um, steps."""

from __future__ import annotations

import numpy as np

__all__ = ["joints_figure", "arms_figure"]


def _arms(result):
    """(role, tag, ArmBench) of each end of ``result`` carried by an arm."""
    from comanip.bench.arm import ArmBench, arm_parts
    from comanip.engine import initial_positions
    from comanip.jit import records
    from comanip.bench.stage import STAGE_STATE
    s = result.scenario
    x_a0, x_b0 = initial_positions(s)
    a, b = records(STAGE_STATE), records(STAGE_STATE)
    a[0]["position"], b[0]["position"] = x_a0, x_b0
    parts = arm_parts(s, result.seed, a, b, 1)
    return [(role, tag, ArmBench(parts, i)) for i, (role, tag) in enumerate((("leader", "a"), ("follower", "b")))
            if parts[0][i]["active"]]


def _joints(log, tag, n):
    return np.stack([log[f"q_{tag}_{j + 1}"] for j in range(n)], axis=1)


def joints_figure(result, path=None):
    """Each arm's joints (rad) against their limits, the share of each step it took and its
    manipulability, over the steps. Saved to ``path`` when given; returns the figure."""
    import matplotlib.pyplot as plt
    arms = _arms(result)
    if not arms:
        raise ValueError(f"scenario {result.scenario.name!r} has no arms to draw")
    fig, axes = plt.subplots(2, len(arms), figsize=(6.5 * len(arms), 6.5), squeeze=False, sharex=True)
    for c, (role, tag, arm) in enumerate(arms):
        q = _joints(result.log, tag, arm.n)
        lo, hi = arm.model[0]["lower"][: arm.n], arm.model[0]["upper"][: arm.n]
        ax = axes[0, c]
        for j in range(arm.n):
            line, = ax.plot(q[:, j], label=f"q{j + 1}")
            for limit in (lo[j], hi[j]):
                if abs(limit) < 4.0:                       # the ±2π limits of a UR would flatten the plot
                    ax.axhline(limit, color=line.get_color(), lw=0.6, ls=":")
        ax.set_title(f"{role}: {getattr(result.scenario, role).arm.model} joints")
        ax.set_ylabel("rad")
        ax.legend(fontsize=7, ncol=4)
        ax = axes[1, c]
        ax.plot(result.log[f"manipulability_{tag}"], color="C0", label="manipulability (m³)")
        ax.axhline(arm.model[0]["floor"], color="C0", ls=":", lw=0.8, label="floor")
        ax.set_ylabel("m³")
        ax.set_xlabel("step")
        twin = ax.twinx()
        twin.plot(result.log[f"arm_fraction_{tag}"], color="C3", lw=0.8, label="share of the step taken")
        twin.set_ylim(-0.05, 1.05)
        twin.set_ylabel("share taken", color="C3")
        ax.legend(fontsize=7, loc="lower left")
    fig.tight_layout()
    if path is not None:
        from comanip.files import save_figure
        save_figure(fig, path, dpi=100)
    return fig


def arms_figure(result, path=None, instants: int = 4):
    """A 3-D view (um, the bench frame) of both ends at ``instants`` steps spread over the episode:
    each arm's skeleton (its link frames' origins by forward kinematics of the logged joints), a
    stage's gripper as a point, and the wire between the ends. Saved to ``path`` when given."""
    import matplotlib.pyplot as plt
    arms = _arms(result)
    log = result.log
    n = len(log["force_norm"])
    steps = np.unique(np.linspace(0, n - 1, max(int(instants), 1)).round().astype(int))
    fig = plt.figure(figsize=(7.5, 6.5))
    ax = fig.add_subplot(projection="3d")
    colours = plt.get_cmap("viridis")(np.linspace(0.0, 0.85, len(steps)))
    for colour, k in zip(colours, steps):
        for role, tag, arm in arms:
            pts = arm.joint_positions_um(_joints(log, tag, arm.n)[k])
            ax.plot(pts[:, 0], pts[:, 1], pts[:, 2], "-o", color=colour, ms=2.5, lw=1.6)
        a, b = log["x_a"][k], log["x_b"][k]
        ax.plot([a[0], b[0]], [a[1], b[1]], [a[2], b[2]], "--", color=colour, lw=1.0, label=f"step {k}")
        ax.scatter(*a, color=colour, marker="^", s=18)
        ax.scatter(*b, color=colour, marker="s", s=18)
    goal = np.asarray(result.scenario.leader.goal_um, float)
    ax.scatter(*goal, color="C3", marker="*", s=60, label="leader's goal")
    ax.set_xlabel("x (um)")
    ax.set_ylabel("y (um)")
    ax.set_zlabel("z (um)")
    ax.set_title(f"{result.scenario.name}: both ends and the wire (dashed); ^ leader, s follower")
    ax.legend(fontsize=7, loc="upper left")
    try:
        ax.set_box_aspect(np.ptp(np.concatenate([ax.get_xlim3d(), ax.get_ylim3d(), ax.get_zlim3d()]).reshape(3, 2),
                                 axis=1))
    except (AttributeError, ValueError):      # pragma: no cover (older matplotlib)
        pass
    fig.tight_layout()
    if path is not None:
        from comanip.files import save_figure
        save_figure(fig, path, dpi=100)
    return fig
