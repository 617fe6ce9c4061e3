"""The paper's figures, drawn from :class:`~comanip.episode.EpisodeResult` objects.

``fig7`` (panels a-h: force, both trajectories, both increments, compensation,
confidence, intention estimate), ``fig8`` (3-D trajectories) and ``fig9`` (the
comparative method beside the proposed one). Each returns a matplotlib Figure;
``save_paper_figures`` writes them as PNG files. ``bench_run_figure`` draws a run of the
two agents from their logs (:class:`comanip.hardware.runlog.BenchRun`);
``evaluation_figure`` the summary of ``comanip evaluate``. Forces in mN, positions in um;
the episodes' positions are in the bench frame (origin: the leader's start).

Every axis names its quantity and unit, every panel with dashed lines or several series
has a legend, and :func:`_place_legends` puts each legend where it covers the least of
any line (raising the y-limit, or moving it outside the panel, when no place inside is
free).
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # figures are files; no screen is needed

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.collections import LineCollection  # noqa: E402
from matplotlib.container import BarContainer  # noqa: E402
from matplotlib.lines import Line2D  # noqa: E402
from matplotlib.patches import Patch  # noqa: E402
from matplotlib.ticker import MaxNLocator  # noqa: E402

from comanip.files import save_figure  # noqa: E402

__all__ = ["fig7", "fig8", "fig9", "save_paper_figures", "bench_run_figure", "evaluation_figure"]

_AXES = ("x", "y", "z")
_COLORS = ("tab:red", "tab:green", "tab:blue")
_LEGEND = dict(fontsize=8.5, framealpha=0.9)
_SLACK = dict(color="0.85", lw=0, zorder=0)


def _components(ax, t, values, names=_AXES, desired=None, norm_label=None, **style):
    """The three components of ``values`` (n, 3) against ``t``, one colour an axis, labelled
    ``names``; ``desired`` (3,) as dashed lines of the same colours; ``norm_label`` adds the
    length in black."""
    style = dict(dict(lw=1.1), **style)
    for i in range(3):
        ax.plot(t, values[:, i], color=_COLORS[i], label=names[i], **style)
        if desired is not None:
            ax.axhline(desired[i], color=_COLORS[i], ls="--", lw=0.9)
    if norm_label:
        ax.plot(t, np.linalg.norm(values, axis=1), color="k", lw=1.3, label=norm_label)


def _dashed(label, color="k", ls="--", lw=0.9):
    """A legend entry for lines drawn without a label (the dashed references)."""
    return Line2D([], [], color=color, ls=ls, lw=lw, label=label)


def _slack_spans(ax, result):
    """Grey bands over the steps where the true wire is slack."""
    slack = result.log["slack"].astype(bool)
    for k in np.flatnonzero(slack):
        ax.axvspan(k - 0.5, k + 0.5, **_SLACK)
    return Patch(facecolor=_SLACK["color"], label="wire slack") if slack.any() else None


def _legend(ax, extra=(), host=None, **kw):
    """A legend on ``host`` (default ``ax``) of ``ax``'s labelled artists and ``extra`` ones
    (proxies for dashed references, the slack band, a twin's lines)."""
    handles, labels = ax.get_legend_handles_labels()
    for h in extra:
        if h is not None:
            handles.append(h)
            labels.append(h.get_label())
    opts = dict(_LEGEND, loc="upper right")
    opts.update(kw)
    return (host or ax).legend(handles, labels, **opts)


# ---- legend placement ------------------------------------------------------------------

_LOCS = ("upper right", "upper left", "lower right", "lower left", "center right", "center left",
         "upper center", "lower center", "center")


def _display_points(line, step_px=2.0):
    """The points of ``line`` in display coordinates: its data points, and points every
    ``step_px`` pixels along its path (a legend must not hide what lies between them either)."""
    xy = np.asarray(line.get_xydata(), float)
    if xy.size == 0:
        return np.empty((0, 2)), np.empty((0, 2))
    d = line.get_transform().transform(xy)
    d = d[np.all(np.isfinite(d), axis=1)]
    if len(d) < 2 or line.get_linestyle() in ("None", "none", " ", ""):
        return d, d
    return d, _along(d, step_px)


def _along(d, step_px):
    """Points every ``step_px`` pixels along the polyline ``d`` (display coordinates, n x 2)."""
    s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(d, axis=0).T))])
    u = np.arange(0.0, s[-1] + step_px, step_px)
    return np.column_stack([np.interp(u, s, d[:, 0]), np.interp(u, s, d[:, 1])])


def _segment_points(collection, step_px=2.0):
    """:func:`_display_points` for a line collection (an errorbar's whiskers): the segments'
    points, and points every ``step_px`` pixels along each."""
    ends, path = [np.empty((0, 2))], [np.empty((0, 2))]
    for seg in collection.get_segments():
        d = collection.get_transform().transform(np.asarray(seg, float))
        d = d[np.all(np.isfinite(d), axis=1)]
        if len(d) >= 2:
            ends.append(d)
            path.append(_along(d, step_px))
    return np.concatenate(ends), np.concatenate(path)


def _inside(points, bbox):
    return ((points[:, 0] >= bbox.x0) & (points[:, 0] <= bbox.x1)
            & (points[:, 1] >= bbox.y0) & (points[:, 1] <= bbox.y1))


def _covered(bbox, lines, obstacles):
    """How badly a legend at ``bbox`` covers the data: the largest fraction of any line's
    visible points, or of its path, inside it, plus the share of its area over other axes or bars."""
    worst = 0.0
    for (points, path), frame in lines:
        for pts in (points, path):
            vis = pts[_inside(pts, frame)]
            if len(vis):
                worst = max(worst, float(np.mean(_inside(vis, bbox))))
    area = max(bbox.width * bbox.height, 1.0)
    for ob, weight in obstacles:
        w = min(bbox.x1, ob.x1) - max(bbox.x0, ob.x0)
        h = min(bbox.y1, ob.y1) - max(bbox.y0, ob.y0)
        if w > 0 and h > 0:
            worst += weight * w * h / area
    return worst


#: The gid of a line that marks an instant across a panel (an event): no data a legend must spare.
_MARK = "comanip-mark"


def _place_legends(fig, tol=0.002, worst=0.03):
    """Move each axes legend of ``fig`` to the corner or side where it covers the least of
    any line (:func:`_covered`). When none covers at most ``tol``, raise the panel's upper
    y-limit to make room at its top; failing that, take the best place found if it covers
    at most ``worst``, else put the legend outside the panel, right."""
    renderer = fig.canvas.get_renderer()
    engine = fig.get_layout_engine()
    if engine is not None:          # the axes take their final places (no need to render)
        engine.execute(fig)
    every = [o for ax in fig.axes for o in (ax, *ax.child_axes)]     # with the insets
    for ax in every:
        leg = ax.get_legend()
        if leg is None:
            continue
        frame = ax.get_window_extent(renderer)
        group = [o for o in every if np.allclose(o.get_position().bounds, ax.get_position().bounds)]

        def score(locs):
            near = [o for o in every if o.get_visible() and frame.overlaps(o.get_window_extent(renderer))]
            lines = [(_display_points(ln), o.get_window_extent(renderer))
                     for o in near for ln in o.get_lines() if ln.get_visible() and ln.get_gid() != _MARK]
            lines += [(_segment_points(c), o.get_window_extent(renderer))
                      for o in near for c in o.collections if isinstance(c, LineCollection) and c.get_visible()]
            obs = [(o.get_tightbbox(renderer), 1.0) for o in near if o not in group and o.axison]
            obs += [(p.get_window_extent(renderer), 0.5) for o in group for bars in o.containers
                    if isinstance(bars, BarContainer) for p in bars.patches if p.get_height() != 0]
            out = []
            for loc in locs:
                leg.set_loc(loc)
                out.append((_covered(leg.get_window_extent(renderer), lines, obs), loc))
            return min(out, key=lambda c: c[0])

        inside = score(_LOCS)
        if inside[0] <= tol:
            leg.set_loc(inside[1])
            continue
        limits = [(o, o.get_ylim()) for o in group if o.name != "3d"]
        height = leg.get_window_extent(renderer).height / max(frame.height, 1.0)
        if limits and height < 0.45:
            for o, (y0, y1) in limits:
                o.set_ylim(y0, y0 + (y1 - y0) / (1.0 - height - 0.04))
            raised = score(("upper right", "upper left", "upper center"))
            if raised[0] <= tol or (raised[0] <= inside[0] and raised[0] <= worst):
                leg.set_loc(raised[1])
                continue
            for o, lim in limits:
                o.set_ylim(*lim)
        if inside[0] <= worst:
            leg.set_loc(inside[1])
            continue
        leg.set_loc("upper left")
        leg.set_bbox_to_anchor((1.02, 1.0), transform=ax.transAxes)


# ---- the paper's figures ---------------------------------------------------------------

def fig7(result):
    """Fig. 7 of the paper for one episode of the proposed method (panels a-h)."""
    L = result.log
    s = result.scenario
    k = np.arange(result.n_steps)
    fig, axes = plt.subplots(4, 2, figsize=(12, 14), constrained_layout=True)
    a, b, c, d, e, f, g, h = axes.ravel()
    desired = _dashed("desired (dashed)")

    _components(a, k, L["force_b_meas"], ("$F_x$", "$F_y$", "$F_z$"), desired=s.follower.desired_force_mN,
                norm_label="$|F|$")
    a.axhline(np.linalg.norm(s.follower.desired_force_mN), color="k", ls="--", lw=0.9)
    _legend(a, [desired, _slack_spans(a, result)], ncol=4)
    a.set(title="(a) force on the wire, follower's sensor", ylabel="force (mN)")

    _components(b, k, L["x_a"], desired=s.leader.goal_um)
    _legend(b, [_dashed("goal (dashed)")], ncol=2)
    b.set(title="(b) leader's trajectory (bench frame)", ylabel="leader position (um)")
    end = max(result.n_steps - 1, 0)
    near = np.flatnonzero(L["leader_mode"] == "approach")
    if near.size:
        ins = b.inset_axes([0.6, 0.34, 0.37, 0.32])
        lo, hi = max(near[0] - 3, 0), min(end, near[-1] + 12)
        goal, start = np.asarray(s.leader.goal_um), np.asarray(s.leader.start_um)
        dist = np.linalg.norm(L["x_a"][lo:hi] - goal, axis=1)
        along = (L["x_a"][lo:hi] - goal) @ (goal - start)
        ins.plot(k[lo:hi], np.sign(along) * dist, "k.-", lw=0.8, ms=3)
        ins.axhline(0, color="0.5", lw=0.6)
        ins.set_xlabel("step", fontsize=8.5, labelpad=1)
        ins.set_ylabel("past goal (um)", fontsize=8.5, labelpad=1)
        ins.tick_params(labelsize=8.5)
        ins.yaxis.set_major_locator(MaxNLocator(4))
        ins.grid(alpha=0.3)

    _components(c, k, L["x_b"])
    _legend(c, [_slack_spans(c, result)], ncol=2)
    c.set(title="(c) follower's trajectory (bench frame)", ylabel="follower position (um)")

    _components(d, k, L["step_a"], norm_label=r"$|\Delta x_a|$")
    d.axhline(s.leader.max_step_um, color="k", ls=":", lw=0.9)
    _legend(d, [_dashed(r"$x_{am}$, max step (dotted)", ls=":")], ncol=2)
    d.set(title="(d) leader's increments $\\Delta x_a$", ylabel="leader step (um)")

    _components(e, k, L["step_b"], norm_label=r"$|\Delta x_b|$")
    _legend(e, [_slack_spans(e, result)], ncol=3)
    e.set(title="(e) follower's increments $\\Delta x_b$", ylabel="follower step (um)")

    _components(f, k, L["compensation"])
    f2 = f.twinx()
    theta = f2.plot(k, np.degrees(L["theta"]), color="0.3", ls="--", lw=1.1, label="θ, right axis (dashed)")
    f2.set_ylabel("angle θ to the desired force (deg)")
    _legend(f, theta, host=f2, ncol=2)
    f.set(title="(f) follower's compensation $\\Delta c_b$ (eq. 11)", ylabel="compensation (um)")

    g.plot(k, L["confidence"], "k", lw=1.3, label="confidence C")
    _legend(g, [_slack_spans(g, result)])
    g.set(title="(g) confidence (eqs. 18-21)", ylabel="confidence", ylim=(-0.03, 1.05))

    for i in range(3):
        h.plot(k, L["estimate"][:, i], color=_COLORS[i], lw=0.7, alpha=0.55, label=_AXES[i])
    for i in range(3):
        h.plot(k, L["step_a"][:, i], color=_COLORS[i], ls="--", lw=2.2, zorder=3)
    _legend(h, [Line2D([], [], color="k", lw=0.7, alpha=0.55, label=r"estimate $\Delta\hat{x}_{ba}$ (thin)"),
                _dashed("leader's real step (thick dashed)", lw=2.2)], ncol=3)
    h.set(title="(h) follower's estimate of the leader's step (eq. 14)", ylabel="leader step (um)")

    for ax in axes.ravel():
        ax.set_xlabel("step")
        ax.grid(alpha=0.3)
    fig.suptitle(f"Fig. 7 - proposed method, scenario '{s.name}', seed {result.seed}")
    _place_legends(fig)
    return fig


def fig8(result):
    """Fig. 8: the 3-D trajectories of the leader (a) and the follower (b), both in the bench
    frame (origin: the leader's start; the follower's own stage reads zero at its start)."""
    L = result.log
    fig = plt.figure(figsize=(12, 5.6), constrained_layout=True)
    panels = (("x_a", "(a) leader"),
              ("x_b", "(b) follower (its own stage reads about [0, 0, 0] at the start)"))
    for j, (key, title) in enumerate(panels):
        ax = fig.add_subplot(1, 2, j + 1, projection="3d")
        p = L[key]
        ax.plot(p[:, 0], p[:, 1], p[:, 2], "k-", lw=1, label="path")
        ax.scatter(*p[0], color="tab:green", s=30, label="start")
        ax.scatter(*p[-1], facecolors="none", edgecolors="tab:red", s=60, linewidths=1.5,
                   label="end")                 # a ring: the goal's cross shows through it
        if key == "x_a":
            ax.scatter(*result.scenario.leader.goal_um, color="tab:orange", marker="x", s=50, label="goal")
        for axis in (ax.xaxis, ax.yaxis, ax.zaxis):
            axis.set_major_locator(MaxNLocator(4))
        ax.tick_params(labelsize=8.5, pad=3)
        ax.set_box_aspect(None, zoom=0.88)      # room for the z label inside the panel
        ax.set_xlabel("x, bench (um)", labelpad=8)
        ax.set_ylabel("y, bench (um)", labelpad=8)
        ax.set_zlabel("z, bench (um)", labelpad=10)
        ax.set_title(title)
        ax.legend(fontsize=8.5, loc="upper left")
    fig.suptitle("Fig. 8 - 3-D trajectories (proposed method), both in the bench frame: origin at the leader's start")
    return fig


_TABLE = (("peak_force_mN", "peak force (mN)", False), ("rms_force_error_mN", "RMS force error (mN)", False),
          ("settle_step", "force within 10 % from (step)", True), ("done_step", "both done at (step)", True),
          ("slack_events", "slack events (count)", True))


def _cell(value, integer: bool) -> str:
    if value is None or not np.isfinite(value):
        return "-"
    return f"{int(round(value))}" if integer and float(value).is_integer() else f"{value:.1f}"


def fig9(proposed, comparative):
    """Fig. 9: the comparative method (Sec. IV) against the proposed one, same scenario and seed."""
    fig, axes = plt.subplots(3, 2, figsize=(12, 10), constrained_layout=True)
    a, b, c, d, e, m = axes.ravel()
    for res, style, name in ((comparative, "-", "comparative"), (proposed, "--", "proposed (dashed)")):
        L = res.log
        k = np.arange(res.n_steps)
        a.plot(k, np.linalg.norm(L["force_b_meas"], axis=1), style, lw=1.2, label=name)
        b.plot(k, np.linalg.norm(L["x_a"] - L["x_a"][0], axis=1), style, label=name)
        c.plot(k, np.linalg.norm(L["x_b"] - L["x_b"][0], axis=1), style, label=name)
        d.plot(k, np.linalg.norm(L["step_a"], axis=1), style, label=name)
        e.plot(k, np.linalg.norm(L["step_b"], axis=1), style, label=name)
    a.axhline(np.linalg.norm(proposed.scenario.follower.desired_force_mN), color="k", ls=":", lw=0.9,
              label="desired $|F_d|$ (dotted)")
    a.set(title="(a) force magnitude on the follower's sensor", ylabel="force (mN)")
    b.set(title="(b) leader: distance from start", ylabel="distance (um)")
    c.set(title="(c) follower: distance from start", ylabel="distance (um)")
    d.set(title="(d) leader's increment length", ylabel="step length (um)")
    e.set(title="(e) follower's increment length", ylabel="step length (um)")
    rows = [[_cell(r.metrics.get(key), integer) for r in (proposed, comparative)] for key, _, integer in _TABLE]
    m.axis("off")
    table = m.table(cellText=rows, rowLabels=[label for _, label, _ in _TABLE],
                    colLabels=["proposed", "comparative"], loc="upper right", cellLoc="center",
                    colWidths=[0.25, 0.25])
    table.auto_set_font_size(False)
    table.set_fontsize(10)
    table.scale(1, 1.7)
    ratio = lambda key: comparative.metrics[key] / proposed.metrics[key] if proposed.metrics[key] else np.nan
    m.text(0.62, 0.16, f"comparative / proposed: peak force x{ratio('peak_force_mN'):.2f}, "
           f"RMS force error x{ratio('rms_force_error_mN'):.2f}", transform=m.transAxes, ha="center", fontsize=10)
    m.set_title("metrics (steps are planning steps)")
    for ax in (a, b, c, d, e):
        ax.set_xlabel("step")
        ax.grid(alpha=0.3)
        ax.legend(**_LEGEND)
    fig.suptitle(f"Fig. 9 - comparative method, scenario '{proposed.scenario.name}', seed {proposed.seed}")
    _place_legends(fig)
    return fig


def save_paper_figures(proposed, comparative, out_dir: str | Path, dpi: int = 110) -> dict[str, Path]:
    """Write fig7.png, fig8.png and fig9.png into ``out_dir``; return their paths."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = {}
    for name, draw in (("fig7", lambda: fig7(proposed)), ("fig8", lambda: fig8(proposed)),
                       ("fig9", lambda: fig9(proposed, comparative))):
        fig = draw()
        try:
            paths[name] = save_figure(fig, out_dir / f"{name}.png", dpi=dpi)
        finally:
            plt.close(fig)
    return paths


# ---- a bench run -----------------------------------------------------------------------

_ROLE_STYLE = {"leader": dict(color="tab:purple"), "follower": dict(color="tab:orange")}


def bench_run_figure(run, scenario=None, rate_hz: float | None = None, events=None):
    """One bench run, from both agents' logs (and the simulated bench's, if there is one).

    (a) the force magnitude each arm read at its planning instants, with the bench's true
    force at any instant (a dot a bench row: the largest since the row before), ``|F_d|``
    and ``max_force``; (b) the follower's force components against the desired ones; (c) the
    leader's position against its goal (its own frame); (d) each arm's step length,
    executed (solid) and as planned before the guard (dotted); (e) each cycle's work time
    against the period, late cycles marked; (f) the interval between cycle starts.
    ``scenario`` gives ``F_d``, the goal and ``max_force``; ``rate_hz`` the period (default:
    the agents' logged rate). All panels share one time axis: s since the first cycle.
    ``events``: ``{label: wall time (s, time.time())}``, each drawn as a thin black line across
    every panel and named in (a)'s legend (``comanip demo --kill``: the kill).
    """
    fig, axes = plt.subplots(3, 2, figsize=(12, 10), sharex=True, constrained_layout=True)
    a, b, c, d, e, f = axes.ravel()
    arms = [x for x in (run.leader, run.follower) if x is not None and x.cycles]
    if rate_hz is None:
        rates = [float(x.start.get("rate_hz")) for x in arms if x.start and x.start.get("rate_hz")]
        rate_hz = rates[0] if rates else None
    span = [run.t(x.t_wall) for x in arms]
    t_lo = min((s[0] for s in span), default=0.0)
    t_hi = max((s[-1] for s in span), default=1.0)
    if run.bench_t_wall is not None and len(run.bench_t_wall):
        tb = run.t(run.bench_t_wall)
        keep = (tb >= t_lo - 0.05) & (tb <= t_hi + 0.05)   # the bench runs before and after the agents
        if keep.any():
            row_ms = 1e3 * float(np.median(np.diff(tb[keep]))) if keep.sum() > 1 else float("nan")
            # one light dot a bench row (its largest force since the row before): a line through
            # them would fill the panel, as the force jumps between each arm's move and the other's
            a.plot(tb[keep], run.bench_peak_mN[keep], ".", color="0.55", ms=2.5, alpha=0.7, zorder=1,
                   label=f"bench, any instant (dots: largest per {row_ms:.0f} ms)")
    for arm in arms:
        t = run.t(arm.t_wall)
        st = _ROLE_STYLE.get(arm.role, {})
        a.plot(t, np.linalg.norm(arm.force_mN, axis=1), lw=1.2, label=f"read by the {arm.role}", **st)
        d.plot(t, np.linalg.norm(arm.step_um, axis=1), lw=1.1, label=f"{arm.role}, executed", **st)
        d.plot(t, np.linalg.norm(arm.planned_um, axis=1), lw=0.9, ls=":", label=f"{arm.role}, planned (dotted)",
               **st)
        e.plot(t, arm.work_ms, lw=0.8, label=arm.role, **st)
        if arm.late.any():
            e.plot(t[arm.late], arm.work_ms[arm.late], "x", ms=5, label=f"{arm.role}: late", **st)
        if arm.cycles > 1:
            f.plot(t[1:], 1e3 * np.diff(arm.t_wall), lw=0.8, label=arm.role, **st)
    if rate_hz:
        for ax in (e, f):
            ax.axhline(1e3 / rate_hz, color="k", ls="--", lw=0.9, label="period (dashed)")
    if scenario is not None:
        a.axhline(np.linalg.norm(scenario.follower.desired_force_mN), color="k", ls=":", lw=0.9,
                  label="desired $|F_d|$ (dotted)")
        a.axhline(scenario.max_force_mN, color="tab:red", ls="--", lw=0.9, label="max force (dashed)")
    if run.follower is not None and run.follower.cycles:
        fl = run.follower
        fd = None if scenario is None else scenario.follower.desired_force_mN
        _components(b, run.t(fl.t_wall), fl.force_mN, ("$F_x$", "$F_y$", "$F_z$"), desired=fd)
        _legend(b, [_dashed("desired (dashed)")] if fd is not None else [], ncol=2)
    if run.leader is not None and run.leader.cycles:
        ld = run.leader
        goal = None if scenario is None else scenario.leader.goal_um
        _components(c, run.t(ld.t_wall), ld.position_um, desired=goal)
        _legend(c, [_dashed("goal (dashed)")] if goal is not None else [], ncol=2)
    for label, t_event in (events or {}).items():
        for ax in axes.ravel():
            ax.axvline(float(run.t(t_event)), color="k", lw=0.9, alpha=0.6, gid=_MARK,
                       label=f"{label} (thin black line)" if ax is a else None)
    a.set(title="(a) force magnitude", ylabel="force (mN)")
    a.set_ylim(bottom=0.0)                 # a magnitude: from zero, so a fall reads as one
    b.set(title="(b) follower's force (dashed: desired)", ylabel="follower force (mN)")
    c.set(title="(c) leader's position, its own frame (dashed: goal)", ylabel="leader position (um)")
    d.set(title="(d) step length: executed (solid), planned (dotted)", ylabel="step length (um)")
    e.set(title="(e) work per cycle (x: late)", ylabel="work time (ms)")
    f.set(title="(f) interval between cycle starts", ylabel="interval (ms)")
    if arms:
        a.set_xlim(t_lo - 0.02 * (t_hi - t_lo), t_hi + 0.02 * (t_hi - t_lo))
    for ax in axes.ravel():
        ax.set_xlabel("time (s)")
        ax.xaxis.set_tick_params(labelbottom=True)
        ax.grid(alpha=0.3)
        if ax.get_legend() is None and ax.get_legend_handles_labels()[0]:
            ax.legend(ncol=2, markerscale=3 if ax is a else 1, **_LEGEND)
    name = scenario.name if scenario is not None else (run.scenario or "?")
    fig.suptitle(f"bench run, scenario '{name}': each arm as its own program")
    _place_legends(fig)
    return fig


# ---- the evaluation --------------------------------------------------------------------

def evaluation_figure(rows: list[dict], max_force_mN: float | None = None, title: str = ""):
    """The summary of ``comanip evaluate`` (:func:`comanip.evaluate.summarise` rows): (a) the
    success rate (each bar labelled with its value; a bar under 1 %, a 0 % one too, also
    shows as a mark of its colour on the axis) and (b) the peak force (bar: p50; whisker: p95; dot: max), per method
    at each noise level. ``max_force_mN`` draws the limit on (b)."""
    methods = list(dict.fromkeys(r["method"] for r in rows))
    noise = sorted({float(r["noise_mN"]) for r in rows})
    by = {(r["method"], float(r["noise_mN"])): r for r in rows}
    fig, (a, b) = plt.subplots(1, 2, figsize=(12, 4.8), constrained_layout=True)
    width = 0.8 / max(len(methods), 1)
    x = np.arange(len(noise))
    for j, m in enumerate(methods):
        xs = x - 0.4 + width * (j + 0.5)
        get = lambda key: np.array([by[(m, n)][key] if (m, n) in by else np.nan for n in noise], float)
        rate = 100.0 * get("success_rate")
        bars = a.bar(xs, rate, width, label=m)
        color = bars.patches[0].get_facecolor() if bars.patches else None
        for xi, r in zip(xs, rate):
            if np.isfinite(r):
                a.text(xi, r + 1.5, f"{r:.0f} %" if r in (0.0, 100.0) else f"{r:.1f} %",
                       ha="center", va="bottom", fontsize=8)
                if r < 1.0:                 # a bar too low to see (0 %): a mark of its colour on the axis
                    a.plot([xi - 0.4 * width, xi + 0.4 * width], [0.0, 0.0], color=color, lw=4,
                           solid_capstyle="butt", clip_on=False, zorder=3)
        p50, p95, pmax = get("peak_p50_mN"), get("peak_p95_mN"), get("peak_max_mN")
        b.bar(xs, p50, width, label=m)
        b.errorbar(xs, p50, yerr=[np.zeros_like(p50), np.clip(p95 - p50, 0, None)], fmt="none",
                   ecolor="k", capsize=3, lw=1)
        b.plot(xs, pmax, "o", color=color, mec="k", ms=5)
    if max_force_mN is not None:
        b.axhline(max_force_mN, color="tab:red", ls="--", lw=0.9, label="max force (dashed)")
    # The level is the noise before the counts' rounding; with counts, the reading's own error
    # (noise and rounding, averaged: what the planners see) is much larger, so it is shown too.
    read = {}
    for n in noise:
        vals = [float(r["reading_noise_mN"]) for r in rows
                if float(r["noise_mN"]) == n and r.get("reading_noise_mN") is not None]
        read[n] = float(np.mean(vals)) if vals else np.nan
    # (evaluate rounds the reading's noise to 1e-3 mN: a level of 0.0125 without counts reads 0.013)
    rounded = any(np.isfinite(read[n]) and abs(read[n] - n) > max(0.01 * n, 2e-3) for n in noise)
    labels = [f"{n:g}\n({read[n]:.2g})" if rounded and np.isfinite(read[n]) else f"{n:g}" for n in noise]
    xlabel = ("reading noise; in brackets, with the rounding to counts (mN per axis)" if rounded
              else "reading noise (mN per axis)")
    a.set(title="(a) success rate", ylabel="success rate (%)", ylim=(0, 122), xticks=x, xticklabels=labels,
          xlabel=xlabel, yticks=np.arange(0, 101, 20))
    b.set(title="(b) peak force: p50 (bar), p95 (whisker), max (dot)", ylabel="peak force (mN)", xticks=x,
          xticklabels=labels, xlabel=xlabel)
    for ax in (a, b):
        ax.grid(alpha=0.3, axis="y")
    a.legend(ncol=max(len(methods), 1), loc="upper center", **_LEGEND)
    b.legend(**_LEGEND)
    if title:
        fig.suptitle(title)
    _place_legends(fig)
    return fig


def batch_figure(result, path: str | Path | None = None):
    """A batch's episodes at a glance (a :class:`~comanip.batch.BatchResult`): the peak force
    over each episode's limit, the steps taken, and the final force error, successes and
    failures apart. Written to ``path`` (atomically) when given; returns the figure."""
    m = result.metrics
    ok = m["success"] == 1.0
    limit = np.array([s.max_force_mN for s in result.scenarios], float)
    panels = ((m["peak_force_mN"] / limit, "peak force / max_force"), (m["steps"], "steps"),
              (m["final_force_error_mN"], "final force error (mN)"))
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.8), constrained_layout=True)
    for ax, (values, label) in zip(axes, panels):
        finite = values[np.isfinite(values)]
        lo, hi = (float(finite.min()), float(finite.max())) if finite.size else (0.0, 1.0)
        pad = max(0.05 * (hi - lo), 0.02 * max(abs(hi), 1e-9))       # a batch of equal values still shows
        bins = np.linspace(lo - pad, hi + pad, 31)
        ax.hist([values[ok & np.isfinite(values)], values[~ok & np.isfinite(values)]], bins=bins, stacked=True,
                color=("tab:green", "tab:red"), label=(f"succeeded ({ok.sum()})", f"failed ({(~ok).sum()})"))
        ax.set_xlabel(label)
        ax.set_ylabel("episodes")
    if np.nanmax(panels[0][0], initial=0.0) > 0.8:
        axes[0].axvline(1.0, color="k", ls="--", lw=0.9, label="the limit")
    axes[0].legend(**_LEGEND)
    fig.suptitle(f"{result.nbatch} episodes, method {result.method}: success {100 * ok.mean():.1f} %")
    if path is not None:
        save_figure(fig, path, dpi=110)
    return fig


def episode_figure(result, path: str | Path | None = None):
    """One episode (an :class:`~comanip.episode.EpisodeResult`) as the paper's Fig. 7 draws it;
    written to ``path`` (atomically) when given; returns the figure."""
    fig = fig7(result)
    if path is not None:
        save_figure(fig, path, dpi=110)
    return fig


__all__ += ["batch_figure", "episode_figure"]
