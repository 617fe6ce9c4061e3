"""The figures as a reader of the paper sees them: every axis names its quantity and unit,
legends explain dashed lines, bands and series and hide no line, text is readable, Fig. 9's
table has units and integer counts, a 0 % bar shows, and a bench run's panels share one
time axis. Each figure is drawn once, from the real drawing functions and real episodes."""

import json
import re

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from matplotlib.colors import to_rgb, to_rgba  # noqa: E402
from matplotlib.container import BarContainer  # noqa: E402
from matplotlib.lines import Line2D  # noqa: E402
from matplotlib.patches import Rectangle  # noqa: E402
from matplotlib.text import Text  # noqa: E402

from comanip import figures  # noqa: E402
from comanip.episode import run_episode  # noqa: E402
from comanip.hardware.runlog import load_run  # noqa: E402
from comanip.scenarios import load_scenario  # noqa: E402

UNITS = {"mN", "um", "s", "ms", "deg", "%", "mN per axis", "step", "count"}
UNITLESS = {"step", "confidence"}                  # quantities that have no unit
LABEL = re.compile(r"^(?P<quantity>.*\w.*) \((?P<unit>[^()]+)\)$")
MAX_HIDDEN = 0.03                                   # of a line's points under a legend
FIGURES = ("fig7", "fig8", "fig9", "run", "evaluation")


def names_quantity_and_unit(label: str) -> bool:
    if label in UNITLESS:
        return True
    m = LABEL.match(label)
    return bool(m) and m["unit"] in UNITS and m["quantity"].strip() not in UNITS


@pytest.mark.parametrize("label, ok", [("force (mN)", True), ("step", True), ("confidence", True),
                                       ("x, bench (um)", True), ("mN", False), ("um", False), ("", False),
                                       ("C", False), ("mN (mN)", False), ("force (dashed)", False)])
def test_the_label_rule_itself(label, ok):
    assert names_quantity_and_unit(label) is ok


# ---- the figures, drawn once ----------------------------------------------------------

def _agent_rows(role, t0, n, rng, rate=100.0):
    fd = np.array([70.0, 50.0, 30.0])
    rows = [{"role": role, "t": 0.0, "event": "start", "t_wall": t0, "scenario": "paper", "rate_hz": rate}]
    for k in range(n):
        pos = (np.array([400.0, 500.0, 100.0]) * min(k / (n - 10), 1.0)).tolist()
        force = (fd * (1.0 + 1.5 * np.exp(-k / 5.0)) + rng.normal(0, 0.5, 3)).tolist()
        rows.append({"role": role, "event": "step", "k": k, "t_wall": t0 + k / rate, "force": force,
                     "seq": k + 1, "status": 0, "position": pos, "step": rng.uniform(1, 5, 3).tolist(),
                     "planned": [5.0, 0.0, 0.0], "done": k == n - 1, "guard": "", "mode": "transport",
                     "work_ms": float(rng.uniform(3, 5)), "late": k == 7})
    return rows + [{"role": role, "event": "end", "reason": "done", "code": 0}]


#: An event drawn on the bench run, as comanip demo --kill draws its kill (wall time, s).
KILL = {"the follower killed": 1000.3}


def _bench_run(tmp_path):
    """A run of both agents and the simulated bench in the logs' format (see runlog.py): the
    bench's rows every 5 ms, its force jumping to 245 mN between one arm's move and the
    other's, as on the real loopback bench."""
    rng = np.random.default_rng(0)
    t0 = 1000.0
    for role, start, n in (("leader", t0, 60), ("follower", t0 + 0.002, 75)):
        (tmp_path / f"{role}.jsonl").write_text(
            "".join(json.dumps(r) + "\n" for r in _agent_rows(role, start, n, rng)))
    bench = [{"t": 0.0, "event": "start", "wall": t0 - 0.5, "scenario": "paper"}]
    for i in range(300):
        t = 0.005 * i
        bench.append({"t": t, "event": "state", "force_norm": 91.0 + rng.normal(0, 1),
                      "peak_mN": 245.0 if i % 3 == 0 else 91.0})
    (tmp_path / "bench.jsonl").write_text("".join(json.dumps(r) + "\n" for r in bench))
    return load_run(tmp_path)


def _summary_rows():
    """summarise() rows for three methods at two levels, with a 0 % and a 100 % success."""
    rows = []
    for noise, rates in ((0.05, (0.0, 0.996, 0.062)), (2.0, (0.0, 1.0, 0.5))):
        for m, rate in zip(("paper", "robust", "comparative"), rates):
            rows.append({"method": m, "noise_mN": noise, "success_rate": rate, "peak_p50_mN": 200.0 + 100 * rate,
                         "peak_p95_mN": 350.0, "peak_max_mN": 420.0, "episodes": 10,
                         "reading_noise_mN": {0.05: 2.26, 2.0: 3.01}[noise]})   # Nano-43 counts
    return rows


@pytest.fixture(scope="module")
def episodes():
    return run_episode("paper", method="proposed"), run_episode("paper", method="comparative")


@pytest.fixture(scope="module")
def drawn(episodes, tmp_path_factory):
    """Each figure, built lazily and drawn once (the legends and layout as in the PNG)."""
    proposed, comparative = episodes
    makers = {"fig7": lambda: figures.fig7(proposed), "fig8": lambda: figures.fig8(proposed),
              "fig9": lambda: figures.fig9(proposed, comparative),
              "run": lambda: figures.bench_run_figure(_bench_run(tmp_path_factory.mktemp("run")),
                                                      load_scenario("paper"), events=KILL),
              "evaluation": lambda: figures.evaluation_figure(_summary_rows(), max_force_mN=500.0)}
    cache = {}

    def get(name):
        if name not in cache:
            fig = makers[name]()
            fig.canvas.draw()
            cache[name] = fig
        return cache[name]

    yield get
    for fig in cache.values():
        plt.close(fig)


def _axes(fig):
    return [o for ax in fig.axes for o in (ax, *ax.child_axes)]     # with the insets


def _groups(fig):
    """The axes of ``fig`` grouped by place: a panel with its twin."""
    groups = []
    for ax in _axes(fig):
        for g in groups:
            if np.allclose(g[0].get_position().bounds, ax.get_position().bounds):
                g.append(ax)
                break
        else:
            groups.append([ax])
    return groups


def _name(ax):
    return ax.get_title() or ax.get_ylabel() or repr(ax)


def _legends(fig):
    return [ax.get_legend() for ax in _axes(fig) if ax.get_legend() is not None] + list(fig.legends)


# ---- every figure ---------------------------------------------------------------------

@pytest.mark.parametrize("name", FIGURES)
def test_every_axis_names_its_quantity_and_unit(drawn, name):
    fig = drawn(name)
    checked = 0
    for ax in _axes(fig):
        if not ax.axison and ax.name != "3d":      # (a 3-D axes hides its 2-D frame)
            assert ax.tables, f"{name} {_name(ax)!r}: an axes without axes"
            continue                        # the table's panel of Fig. 9
        for which in ("x", "y", "z"):
            axis = getattr(ax, f"{which}axis", None)
            if axis is None or not axis.get_visible():
                continue                    # a twin's hidden x axis
            label = axis.get_label().get_text()
            assert names_quantity_and_unit(label), f"{name} {_name(ax)!r}: {which} label {label!r}"
            checked += 1
    assert checked >= 2


@pytest.mark.parametrize("name", FIGURES)
def test_a_legend_explains_dashes_bands_and_several_series(drawn, name):
    fig = drawn(name)
    for group in _groups(fig):
        lines = [ln for ax in group for ln in ax.get_lines() if ln.get_visible()]
        series = [ln for ln in lines if len(ln.get_xdata()) > 2]
        dashed = {ln.get_linestyle() for ln in lines if ln.get_linestyle() in ("--", ":", "-.")}
        bars = [c for ax in group for c in ax.containers if isinstance(c, BarContainer)]
        in_bars = {id(p) for c in bars for p in c.patches}
        bands = [p for ax in group for p in ax.patches if isinstance(p, Rectangle) and id(p) not in in_bars]
        if not (len(series) >= 2 or dashed or bands or len(bars) >= 2):
            continue
        legends = [ax.get_legend() for ax in group if ax.get_legend() is not None]
        where = f"{name} {_name(group[0])!r}"
        assert legends, f"{where}: no legend for {len(series)} series, dashes {dashed}, {len(bands)} bands"
        handles = [h for leg in legends for h in leg.legend_handles]
        styles = {h.get_linestyle() for h in handles if isinstance(h, Line2D)}
        assert dashed <= styles, f"{where}: the legend has no entry for the {dashed - styles} lines"
        if bands:
            colours = {tuple(np.round(h.get_facecolor(), 3)) for h in handles if isinstance(h, Rectangle)}
            assert tuple(np.round(bands[0].get_facecolor(), 3)) in colours, f"{where}: the band has no legend entry"


def _points(line):
    """A line's data points in display coordinates (a two-point reference line: along it)."""
    xy = line.get_transform().transform(np.asarray(line.get_xydata(), float))
    xy = xy[np.all(np.isfinite(xy), axis=1)]
    if len(xy) == 2 and line.get_linestyle() not in ("None", "none", "", " "):
        xy = xy[0] + np.linspace(0, 1, 200)[:, None] * (xy[1] - xy[0])
    return xy


def _within(xy, bbox):
    return (xy[:, 0] >= bbox.x0) & (xy[:, 0] <= bbox.x1) & (xy[:, 1] >= bbox.y0) & (xy[:, 1] <= bbox.y1)


@pytest.mark.parametrize("name", FIGURES)
def test_no_legend_hides_a_line(drawn, name):
    fig = drawn(name)
    renderer = fig.canvas.get_renderer()
    for leg in _legends(fig):
        box = leg.get_window_extent(renderer)
        for ax in _axes(fig):
            frame = ax.get_window_extent(renderer)
            for line in ax.get_lines():
                if line.get_gid() == figures._MARK:
                    continue                # an instant across the panel, not data: see the events' test
                xy = _points(line)
                xy = xy[_within(xy, frame)]
                if len(xy):
                    hidden = float(np.mean(_within(xy, box)))
                    assert hidden <= MAX_HIDDEN, \
                        f"{name} {_name(ax)!r}: a legend hides {hidden:.0%} of line {line.get_label()!r}"


@pytest.mark.parametrize("name", FIGURES)
def test_text_is_readable_and_legend_names_are_not_code(drawn, name):
    fig = drawn(name)
    texts = [t for t in fig.findobj(Text) if t.get_visible() and t.get_text().strip()]
    small = sorted({(t.get_fontsize(), t.get_text()) for t in texts if t.get_fontsize() < 8})
    assert not small, f"{name}: text under 8 pt: {small[:5]}"
    for leg in _legends(fig):
        for t in leg.get_texts():
            plain = re.sub(r"\$[^$]*\$", "", t.get_text())    # mathtext renders subscripts
            assert "_" not in plain, f"{name}: legend entry {t.get_text()!r} reads as code"


# ---- one figure each ------------------------------------------------------------------

def test_fig7_draws_the_leaders_real_step_over_the_estimate(drawn, episodes):
    fig = drawn("fig7")
    (h,) = [ax for ax in fig.axes if ax.get_title().startswith("(h)")]
    step = episodes[0].log["step_a"]
    real = [ln for ln in h.get_lines() if any(np.array_equal(ln.get_ydata(), step[:, i]) for i in range(3))]
    others = [ln for ln in h.get_lines() if ln not in real and len(ln.get_xdata()) > 2]
    assert len(real) == 3 and others
    assert min(ln.get_linewidth() for ln in real) >= 1.5 * max(ln.get_linewidth() for ln in others)
    assert min(ln.get_zorder() for ln in real) > max(ln.get_zorder() for ln in others)


def test_fig8_says_which_frame(drawn):
    axes3d = [ax for ax in drawn("fig8").axes if ax.name == "3d"]
    assert len(axes3d) == 2
    for ax in axes3d:
        words = " ".join([ax.get_title(), ax.get_xlabel(), ax.get_ylabel(), ax.get_zlabel()])
        assert "bench" in words, f"{ax.get_title()!r}: which frame?"


def test_fig8_tick_labels_do_not_overlap(drawn):
    fig = drawn("fig8")
    renderer = fig.canvas.get_renderer()
    for ax in (ax for ax in fig.axes if ax.name == "3d"):
        for axis in (ax.xaxis, ax.yaxis, ax.zaxis):
            lo, hi = sorted(axis.get_view_interval())
            boxes = [(t.label1.get_text(), t.label1.get_window_extent(renderer)) for t in axis.get_major_ticks()
                     if lo <= t.get_loc() <= hi and t.label1.get_visible() and t.label1.get_text()]
            assert len(boxes) >= 3
            for i, (s1, b1) in enumerate(boxes):
                for s2, b2 in boxes[i + 1:]:
                    assert not b1.overlaps(b2), f"{ax.get_title()!r} {axis.axis_name}: {s1} and {s2} overlap"


def test_fig9_table_has_units_and_integer_counts(drawn, episodes):
    fig = drawn("fig9")
    (table,) = [t for ax in fig.axes for t in ax.tables]
    cells = [c.get_text().get_text() for c in table.get_celld().values()]
    number = re.compile(r"^-?\d+(\.\d+)?$")
    labels = [c for c in cells if c and not number.match(c) and c not in ("proposed", "comparative", "-")]
    assert len(labels) >= 5 and all(names_quantity_and_unit(c) for c in labels), labels
    for res in episodes:
        for key in ("settle_step", "done_step", "slack_events"):
            v = res.metrics[key]
            assert f"{int(v)}" in cells and f"{v:.1f}" not in cells, (key, v, cells)


def test_a_run_marks_its_events_on_every_panel_and_names_them_once(drawn):
    fig = drawn("run")
    panels = [ax for ax in fig.axes if ax.get_title().startswith("(")]
    assert len(panels) == 6
    for ax in panels:
        marks = [ln for ln in ax.get_lines() if ln.get_gid() == figures._MARK]
        assert len(marks) == 1
        t0 = 1000.0                                        # the first cycle: the run's origin
        assert np.allclose(marks[0].get_xdata(), 1000.3 - t0)
    labels = [t.get_text() for t in panels[0].get_legend().get_texts()]
    assert "the follower killed (thin black line)" in labels
    renderer = fig.canvas.get_renderer()
    for ax in panels:                                      # a legend may cross a mark, not hide it
        mark = next(ln for ln in ax.get_lines() if ln.get_gid() == figures._MARK)
        xy = _points(mark)
        xy = xy[_within(xy, ax.get_window_extent(renderer))]
        legend = ax.get_legend()
        if legend is not None:
            assert np.mean(_within(xy, legend.get_window_extent(renderer))) <= 0.5
    assert all(ax.get_legend() is None or not any("killed" in t.get_text() for t in ax.get_legend().get_texts())
               for ax in panels[1:])
    assert panels[0].get_ylim()[0] == 0.0                  # a magnitude, from zero


def test_summary_says_the_noise_before_and_after_the_counts(drawn):
    """evaluate's levels are the noise before the Nano-43's rounding; the planners see the
    rounded reading's, 2.26 mN at the level 0.05: both are on the axis."""
    fig = drawn("evaluation")
    for ax in fig.axes[:2]:
        assert [t.get_text() for t in ax.get_xticklabels()] == ["0.05\n(2.3)", "2\n(3)"]
        assert "with the rounding to counts" in ax.get_xlabel()
    plain = figures.evaluation_figure([dict(r, reading_noise_mN=r["noise_mN"]) for r in _summary_rows()])
    assert [t.get_text() for t in plain.axes[0].get_xticklabels()] == ["0.05", "2"]
    assert plain.axes[0].get_xlabel() == "reading noise (mN per axis)"
    plt.close(plain)
    # without counts, evaluate's rounding of the reading noise to 1e-3 mN is no rounding to counts
    fine = figures.evaluation_figure([dict(r, noise_mN=0.0125, reading_noise_mN=0.013) for r in _summary_rows()])
    assert fine.axes[0].get_xlabel() == "reading noise (mN per axis)"
    plt.close(fine)


def test_summary_shows_a_zero_percent_bar(drawn):
    fig = drawn("evaluation")
    (a,) = [ax for ax in fig.axes if ax.get_title().startswith("(a)")]
    zero = [p for c in a.containers if isinstance(c, BarContainer) for p in c.patches if p.get_height() == 0]
    assert len(zero) == 2                   # the paper method at both levels
    for bar in zero:
        lo, hi = bar.get_x(), bar.get_x() + bar.get_width()
        labels = [t for t in a.texts if lo <= t.get_position()[0] <= hi and t.get_position()[1] < 10
                  and "0" in t.get_text()]
        marks = [ln for ln in a.get_lines() if ln.get_linewidth() >= 2 and len(ln.get_xdata())
                 and np.all((np.asarray(ln.get_xdata()) >= lo) & (np.asarray(ln.get_xdata()) <= hi))
                 and np.allclose(ln.get_ydata(), 0)]
        assert labels and marks, f"the 0 % bar at x={bar.get_x() + bar.get_width() / 2:.2f} is invisible"
        assert np.allclose(to_rgba(marks[0].get_color()), bar.get_facecolor())     # the method's colour


def test_bench_run_panels_share_one_time_axis_and_the_bench_trace_is_light(drawn):
    fig = drawn("run")
    limits = {tuple(np.round(ax.get_xlim(), 9)) for ax in fig.axes}
    assert len(limits) == 1, f"panels with different time axes: {limits}"
    (a,) = [ax for ax in fig.axes if ax.get_title().startswith("(a)")]
    trace = [ln for ln in a.get_lines() if ln.get_label().startswith("bench")]
    assert len(trace) == 1
    # a solid line through every bench row fills the panel: dots, or a hairline
    assert trace[0].get_linestyle() == "None" or trace[0].get_linewidth() <= 0.5
    assert to_rgba(trace[0].get_color(), trace[0].get_alpha())[3] <= 0.8 or np.mean(to_rgb(trace[0].get_color())) >= 0.5


def test_a_result_draws_itself(tmp_path):
    from comanip.batch import run_batch
    from comanip.episode import run_episode
    fig = run_episode("paper", max_steps=40).plot(tmp_path / "episode.png")
    assert (tmp_path / "episode.png").stat().st_size > 10_000 and len(fig.axes) >= 8
    batch = run_batch("paper", "robust", seeds=range(4), max_steps=60, guard=True)
    fig = batch.plot(tmp_path / "batch.png")
    assert (tmp_path / "batch.png").stat().st_size > 10_000 and len(fig.axes) == 3
    assert "4 episodes" in fig._suptitle.get_text()


def _segment_points(collection):
    """A line collection's segments (an errorbar's whiskers) as points 200 to a segment, in
    display coordinates."""
    out = [np.empty((0, 2))]
    for seg in collection.get_segments():
        seg = np.asarray(seg, float)
        if len(seg) >= 2:
            d = collection.get_transform().transform(seg)
            for p, q in zip(d[:-1], d[1:]):
                out.append(p + np.linspace(0, 1, 200)[:, None] * (q - p))
    xy = np.concatenate(out)
    return xy[np.all(np.isfinite(xy), axis=1)]


def test_the_evaluation_legend_hides_no_whisker():
    """One method at four noise levels, the limit at 500 mN, as `comanip evaluate` draws the
    bench's rows: the legend of (b) covers neither a dot nor a whisker (p50 to p95)."""
    rows = [{"method": "robust", "noise_mN": n, "success_rate": r, "peak_p50_mN": p50, "peak_p95_mN": p95,
             "peak_max_mN": pmax, "episodes": 500}
            for n, r, p50, p95, pmax in ((0.05, 0.994, 138, 261, 334), (2, 0.998, 138, 249, 331),
                                         (5, 0.986, 145, 281, 363), (8, 0.976, 156, 324, 362))]
    fig = figures.evaluation_figure(rows, max_force_mN=500.0)
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    b = fig.axes[1]
    box = b.get_legend().get_window_extent(renderer)
    frame = b.get_window_extent(renderer)
    for c in b.collections:
        xy = _segment_points(c)
        xy = xy[_within(xy, frame)]
        if len(xy):
            hidden = float(np.mean(_within(xy, box)))
            assert hidden <= MAX_HIDDEN, f"the legend of (b) hides {hidden:.0%} of the whiskers"
    plt.close(fig)
