"""The paper's figures, drawn from :class:`~comanip.episode.EpisodeResult` objects.

``fig7`` (panels a-h: force, both trajectories, both increments, compensation,
confidence, intention estimate), ``fig8`` (3-D trajectories) and ``fig9`` (the
comparative method beside the proposed one). Each returns a matplotlib Figure;
``save_paper_figures`` writes them as PNG files. ``bench_run_figure`` draws a run of the
two agents from their logs (:class:`comanip.hardware.runlog.BenchRun`). Forces in mN,
positions in um.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # figures are files; no screen is needed

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

__all__ = ["fig7", "fig8", "fig9", "save_paper_figures", "bench_run_figure", "evaluation_figure"]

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


_ROLE_STYLE = {"leader": dict(color="tab:purple"), "follower": dict(color="tab:orange")}


def bench_run_figure(run, scenario=None, rate_hz: float | None = None):
    """One bench run, from both agents' logs (and the simulated bench's, if there is one).

    (a) the force magnitude each arm read at its planning instants, with the bench's true
    force at any instant, ``|F_d|`` and ``max_force``; (b) the follower's force components
    against the desired ones; (c) the leader's position against its goal (its own frame);
    (d) each arm's step length, executed (solid) and as planned before the guard (dotted);
    (e) each cycle's work time against the period, late cycles marked; (f) the interval
    between cycle starts. ``scenario`` gives ``F_d``, the goal and ``max_force``;
    ``rate_hz`` the period (default: the agents' logged rate). Time in s since the first
    cycle.
    """
    fig, axes = plt.subplots(3, 2, figsize=(12, 10), constrained_layout=True)
    a, b, c, d, e, f = axes.ravel()
    arms = [x for x in (run.leader, run.follower) if x is not None and x.cycles]
    if run.bench_t_wall is not None:
        tb = run.t(run.bench_t_wall)
        keep = tb >= -0.05                  # the bench runs before the agents start: not drawn
        a.plot(tb[keep], run.bench_peak_mN[keep], color="0.75", lw=0.8, label="bench, any instant")
    for arm in arms:
        t = run.t(arm.t_wall)
        st = _ROLE_STYLE.get(arm.role, {})
        a.plot(t, np.linalg.norm(arm.force_mN, axis=1), lw=1.2, label=f"read by the {arm.role}", **st)
        d.plot(t, np.linalg.norm(arm.step_um, axis=1), lw=1.1, label=f"{arm.role}, executed", **st)
        d.plot(t, np.linalg.norm(arm.planned_um, axis=1), lw=0.9, ls=":", label=f"{arm.role}, planned", **st)
        e.plot(t, arm.work_ms, lw=0.8, label=arm.role, **st)
        if arm.late.any():
            e.plot(t[arm.late], arm.work_ms[arm.late], "x", ms=5, label=f"{arm.role}: late", **st)
        if arm.cycles > 1:
            f.plot(t[1:], 1e3 * np.diff(arm.t_wall), lw=0.8, label=arm.role, **st)
    if rate_hz is None:
        rates = [float(x.start.get("rate_hz")) for x in arms if x.start and x.start.get("rate_hz")]
        rate_hz = rates[0] if rates else None
    if rate_hz:
        for ax in (e, f):
            ax.axhline(1e3 / rate_hz, color="k", ls="--", lw=0.8, label="period")
    if scenario is not None:
        a.axhline(np.linalg.norm(scenario.follower.desired_force_mN), color="k", ls=":", lw=0.8, label="|F_d|")
        a.axhline(scenario.max_force_mN, color="tab:red", ls="--", lw=0.8, label="max_force")
    if run.follower is not None and run.follower.cycles:
        fl = run.follower
        _components(b, run.t(fl.t_wall), fl.force_mN, "F_",
                    desired=None if scenario is None else scenario.follower.desired_force_mN)
    if run.leader is not None and run.leader.cycles:
        ld = run.leader
        _components(c, run.t(ld.t_wall), ld.position_um, "x_",
                    desired=None if scenario is None else scenario.leader.goal_um)
    a.set(title="(a) force magnitude", ylabel="mN")
    b.set(title="(b) follower's force (dashed: desired)", ylabel="mN")
    c.set(title="(c) leader's position, its own frame (dashed: goal)", ylabel="um")
    d.set(title="(d) step length: executed (solid), planned (dotted)", ylabel="um")
    e.set(title="(e) work per cycle (x: late)", ylabel="ms")
    f.set(title="(f) interval between cycle starts", ylabel="ms")
    for ax in axes.ravel():
        ax.set_xlabel("time (s)")
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7, ncol=2, loc="upper right")
    name = scenario.name if scenario is not None else (run.scenario or "?")
    fig.suptitle(f"bench run, scenario '{name}': each arm as its own program")
    return fig


def evaluation_figure(rows: list[dict], max_force_mN: float | None = None, title: str = ""):
    """The summary of ``comanip evaluate`` (:func:`comanip.evaluate.summarise` rows): (a) the
    success rate and (b) the peak force (bar: p50; whisker: p95; dot: max), per method at
    each noise level. ``max_force_mN`` draws the limit on (b)."""
    methods = list(dict.fromkeys(r["method"] for r in rows))
    noise = sorted({float(r["noise_mN"]) for r in rows})
    by = {(r["method"], float(r["noise_mN"])): r for r in rows}
    fig, (a, b) = plt.subplots(1, 2, figsize=(12, 4.5), constrained_layout=True)
    width = 0.8 / max(len(methods), 1)
    x = np.arange(len(noise))
    for j, m in enumerate(methods):
        xs = x - 0.4 + width * (j + 0.5)
        get = lambda key: np.array([by[(m, n)][key] if (m, n) in by else np.nan for n in noise], float)
        a.bar(xs, 100.0 * get("success_rate"), width, label=m)
        p50, p95, pmax = get("peak_p50_mN"), get("peak_p95_mN"), get("peak_max_mN")
        bars = b.bar(xs, p50, width, label=m)
        color = bars.patches[0].get_facecolor() if bars.patches else None
        b.errorbar(xs, p50, yerr=[np.zeros_like(p50), np.clip(p95 - p50, 0, None)], fmt="none",
                   ecolor="k", capsize=3, lw=1)
        b.plot(xs, pmax, "o", color=color, mec="k", ms=5)
    if max_force_mN is not None:
        b.axhline(max_force_mN, color="tab:red", ls="--", lw=0.9, label="max_force")
    labels = [f"{n:g}" for n in noise]
    a.set(title="(a) success rate", ylabel="%", ylim=(0, 105), xticks=x, xticklabels=labels,
          xlabel="sensor noise (mN per axis)")
    b.set(title="(b) peak force: p50 (bar), p95 (whisker), max (dot)", ylabel="mN", xticks=x,
          xticklabels=labels, xlabel="sensor noise (mN per axis)")
    for ax in (a, b):
        ax.grid(alpha=0.3, axis="y")
    b.legend(fontsize=8)                    # one legend: the colours are the same in (a)
    if title:
        fig.suptitle(title)
    return fig
