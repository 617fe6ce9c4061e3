"""The paper's figures, drawn from :class:`~comanip.episode.EpisodeResult` objects.

``fig7`` (panels a-h: force, both trajectories, both increments, compensation,
confidence, intention estimate), ``fig8`` (3-D trajectories) and ``fig9`` (the
comparative method beside the proposed one). Each returns a matplotlib Figure;
``save_paper_figures`` writes them as PNG files. Forces in mN, positions in um.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # figures are files; no screen is needed

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

__all__ = ["fig7", "fig8", "fig9", "save_paper_figures"]

_AXES = ("x", "y", "z")
_COLORS = ("tab:red", "tab:green", "tab:blue")


def _components(ax, steps, values, label_prefix, desired=None, norm=False):
    for i in range(3):
        ax.plot(steps, values[:, i], color=_COLORS[i], lw=1.1, label=f"{label_prefix}{_AXES[i]}")
        if desired is not None:
            ax.axhline(desired[i], color=_COLORS[i], ls="--", lw=0.8)
    if norm:
        ax.plot(steps, np.linalg.norm(values, axis=1), color="k", lw=1.3, label=f"|{label_prefix.rstrip('_')}|")


def _slack_spans(ax, result):
    slack = result.log["slack"].astype(bool)
    for k in np.flatnonzero(slack):
        ax.axvspan(k - 0.5, k + 0.5, color="0.85", lw=0, zorder=0)


def fig7(result):
    """Fig. 7 of the paper for one episode of the proposed method (panels a-h)."""
    L = result.log
    s = result.scenario
    k = np.arange(result.n_steps)
    fig, axes = plt.subplots(4, 2, figsize=(12, 13), constrained_layout=True)
    a, b, c, d, e, f, g, h = axes.ravel()

    _components(a, k, L["force_b_meas"], "F_", desired=s.follower.desired_force_mN, norm=True)
    a.axhline(np.linalg.norm(s.follower.desired_force_mN), color="k", ls="--", lw=0.8)
    _slack_spans(a, result)
    a.set(title="(a) force on the wire, follower's sensor", ylabel="mN")

    _components(b, k, L["x_a"], "x_", desired=s.leader.goal_um)
    b.set(title="(b) leader's trajectory (dashed: goal)", ylabel="um")
    end = max(result.n_steps - 1, 0)
    near = np.flatnonzero(L["leader_mode"] == "approach")
    if near.size:
        ins = b.inset_axes([0.55, 0.08, 0.4, 0.4])
        lo, hi = max(near[0] - 3, 0), min(end, near[-1] + 12)
        dist = np.linalg.norm(L["x_a"][lo:hi] - np.asarray(s.leader.goal_um), axis=1)
        along = (L["x_a"][lo:hi] - np.asarray(s.leader.goal_um)) @ (
            np.asarray(s.leader.goal_um) - np.asarray(s.leader.start_um))
        ins.plot(k[lo:hi], np.sign(along) * dist, "k.-", lw=0.8, ms=3)
        ins.axhline(0, color="0.5", lw=0.6)
        ins.set_title("signed distance past goal (um)", fontsize=7)
        ins.tick_params(labelsize=6)

    _components(c, k, L["x_b"], "x_")
    _slack_spans(c, result)
    c.set(title="(c) follower's trajectory", ylabel="um")

    _components(d, k, L["step_a"], "dx_", norm=True)
    d.axhline(s.leader.max_step_um, color="k", ls=":", lw=0.8, label="x_am")
    d.set(title="(d) leader's increments", ylabel="um")

    _components(e, k, L["step_b"], "dx_", norm=True)
    _slack_spans(e, result)
    e.set(title="(e) follower's increments", ylabel="um")

    _components(f, k, L["compensation"], "dc_")
    f2 = f.twinx()
    f2.plot(k, np.degrees(L["theta"]), color="0.4", ls="--", lw=1, label="θ (deg)")
    f2.set_ylabel("θ to desired direction (deg)")
    f.set(title="(f) follower's compensation Δc_b (eq. 11)", ylabel="um")

    g.plot(k, L["confidence"], "k", lw=1.3, label="C")
    _slack_spans(g, result)
    g.set(title="(g) confidence (eqs. 18-21)", ylabel="C", ylim=(-0.03, 1.05))

    _components(h, k, L["estimate"], "est_")
    for i in range(3):
        h.plot(k, L["step_a"][:, i], color=_COLORS[i], ls=":", lw=0.9)
    h.set(title="(h) estimate of the leader's step Δx̂ (dotted: the leader's real step)", ylabel="um")

    for ax in axes.ravel():
        ax.set_xlabel("step")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, ncol=4, loc="upper right")
    fig.suptitle(f"Fig. 7 - proposed method, scenario '{s.name}', seed {result.seed}")
    return fig


def fig8(result):
    """Fig. 8: the 3-D trajectories of the leader (a) and the follower (b)."""
    L = result.log
    fig = plt.figure(figsize=(11, 5), constrained_layout=True)
    for j, (key, title) in enumerate((("x_a", "(a) leader"), ("x_b", "(b) follower"))):
        ax = fig.add_subplot(1, 2, j + 1, projection="3d")
        p = L[key]
        ax.plot(p[:, 0], p[:, 1], p[:, 2], "k-", lw=1)
        ax.scatter(*p[0], color="tab:green", s=30, label="start")
        ax.scatter(*p[-1], color="tab:red", s=30, label="end")
        if key == "x_a":
            ax.scatter(*result.scenario.leader.goal_um, color="tab:orange", marker="x", s=50, label="goal")
        ax.set(title=title, xlabel="x (um)", ylabel="y (um)", zlabel="z (um)")
        ax.legend(fontsize=8)
    fig.suptitle("Fig. 8 - 3-D trajectories (proposed method)")
    return fig


def fig9(proposed, comparative):
    """Fig. 9: the comparative method (Sec. IV) against the proposed one, same scenario and seed."""
    fig, axes = plt.subplots(3, 2, figsize=(12, 10), constrained_layout=True)
    a, b, c, d, e, m = axes.ravel()
    for res, style, name in ((comparative, "-", "comparative"), (proposed, "--", "proposed")):
        L = res.log
        k = np.arange(res.n_steps)
        a.plot(k, np.linalg.norm(L["force_b_meas"], axis=1), style, lw=1.2, label=name)
        b.plot(k, np.linalg.norm(L["x_a"] - L["x_a"][0], axis=1), style, label=name)
        c.plot(k, np.linalg.norm(L["x_b"] - L["x_b"][0], axis=1), style, label=name)
        d.plot(k, np.linalg.norm(L["step_a"], axis=1), style, label=name)
        e.plot(k, np.linalg.norm(L["step_b"], axis=1), style, label=name)
    a.axhline(np.linalg.norm(proposed.scenario.follower.desired_force_mN), color="k", ls=":", lw=0.8,
              label="|F_d|")
    a.set(title="(a) force magnitude on the follower's sensor", ylabel="mN")
    b.set(title="(b) leader: distance from start", ylabel="um")
    c.set(title="(c) follower: distance from start", ylabel="um")
    d.set(title="(d) leader's increment length", ylabel="um")
    e.set(title="(e) follower's increment length", ylabel="um")
    keys = ("peak_force_mN", "rms_force_error_mN", "settle_step", "done_step", "slack_events")
    rows = [[f"{r.metrics[k]:.1f}" for k in keys] for r in (proposed, comparative)]
    m.axis("off")
    table = m.table(cellText=rows, rowLabels=["proposed", "comparative"],
                    colLabels=["peak (mN)", "RMS err (mN)", "settle", "done", "slack"], loc="center")
    table.scale(1, 1.6)
    m.set_title("metrics")
    for ax in (a, b, c, d, e):
        ax.set_xlabel("step")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle(f"Fig. 9 - comparative method, scenario '{proposed.scenario.name}', seed {proposed.seed}")
    return fig


def save_paper_figures(proposed, comparative, out_dir: str | Path, dpi: int = 110) -> dict[str, Path]:
    """Write fig7.png, fig8.png and fig9.png into ``out_dir``; return their paths."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = {}
    for name, fig in (("fig7", fig7(proposed)), ("fig8", fig8(proposed)), ("fig9", fig9(proposed, comparative))):
        path = out_dir / f"{name}.png"
        fig.savefig(path, dpi=dpi)
        plt.close(fig)
        paths[name] = path
    return paths
