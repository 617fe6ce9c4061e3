"""`comanip evaluate`: same episodes for every method, append-only results, resume."""

import json

import numpy as np
import pytest

from comanip.cli import main
from comanip.evaluate import evaluate, random_scenario


def test_random_scenarios_are_seeded_and_shared_across_noise():
    a, _ = random_scenario(3, 7, 0.5)
    b, _ = random_scenario(3, 7, 2.0)
    c, _ = random_scenario(3, 8, 0.5)
    assert a.leader.goal_um == b.leader.goal_um and a.seed == b.seed
    assert a.leader.goal_um != c.leader.goal_um
    assert b.sensor.samples == 50 and abs(b.sensor.reading_noise_mN - 2.0) < 0.05


def test_evaluate_writes_as_it_goes_and_resumes(tmp_path):
    rows = evaluate(episodes=2, noise=(0.5,), methods=("paper", "robust"), out=tmp_path, workers=1,
                    progress=False)
    lines = (tmp_path / "episodes.jsonl").read_text().splitlines()
    assert len(lines) == 4 and {r["method"] for r in rows} == {"paper", "robust"}
    assert (tmp_path / "summary.csv").exists() and json.loads((tmp_path / "summary.json").read_text())
    assert (tmp_path / "summary.png").read_bytes()[:4] == b"\x89PNG"
    # a killed run: drop a line and cut another; --resume redoes only those
    (tmp_path / "episodes.jsonl").write_text("\n".join(lines[:2]) + "\n" + lines[2][:10])
    evaluate(episodes=2, noise=(0.5,), methods=("paper", "robust"), out=tmp_path, workers=1,
             progress=False, resume=True)
    recs = [json.loads(x) for x in (tmp_path / "episodes.jsonl").read_text().splitlines()
            if x.strip().endswith("}")]
    assert len({(r["index"], r["method"]) for r in recs}) == 4


def test_cli(tmp_path, capsys):
    assert main(["evaluate", "--episodes", "1", "--noise", "2", "--methods", "robust", "--guard",
                 "--workers", "1", "--out", str(tmp_path)]) == 0
    assert "robust" in capsys.readouterr().out
    assert main(["evaluate", "--methods", "nope", "--out", str(tmp_path)]) == 2


def test_resume_refuses_other_options(tmp_path):
    import pytest
    from comanip.evaluate import evaluate
    evaluate(episodes=1, noise=(0.05,), methods=("comparative",), seed=0, out=tmp_path, workers=1, progress=False)
    with pytest.raises(ValueError, match="seed"):
        evaluate(episodes=1, noise=(0.05,), methods=("comparative",), seed=1, out=tmp_path, workers=1,
                 progress=False, resume=True)


def _record_of_run_episode(seed, index, method, noise, guard, faults):
    """Episode ``index``'s record as one run_episode of its random scenario gives it (what run_one wrote)."""
    import math

    from comanip.episode import run_episode
    from comanip.evaluate import METHOD_ALIASES
    scenario, kind = random_scenario(seed, index, noise, faults=faults)
    rec = {"index": index, "method": method, "noise_mN": noise, "fault": kind,
           "reading_noise_mN": scenario.sensor.reading_noise_mN, "guard": guard}
    try:
        res = run_episode(scenario, METHOD_ALIASES[method], guard=guard)
        m = {**res.metrics, "guard_reason": res.extras.get("guard_reason", ""), "error": ""}
    except Exception as exc:
        m = {"success": 0.0, "error": f"{type(exc).__name__}: {exc}"}
    rec.update({k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in m.items()})
    return rec


@pytest.mark.parametrize("guard, split", [(True, True), (False, True), (False, False)])
def test_chunked_records_equal_one_run_episode_each(tmp_path, monkeypatch, guard, split):
    """The chunks (run_batch on threads) write, key for key and value for value, what one run_episode of
    each random scenario gives; unguarded, a dropout is refused by its planner and recorded in that
    episode alone: it runs on its own (``split``), or its chunk's batch raises and the chunk falls back
    to its episodes one by one."""
    import comanip.evaluate
    from comanip.evaluate import CHUNK_MAX
    if not split:
        monkeypatch.setattr(comanip.evaluate, "_may_be_refused", lambda scenario: False)
    alone, one_by_one = [], comanip.evaluate._one_by_one
    monkeypatch.setattr(comanip.evaluate, "_one_by_one",
                        lambda job, indices: alone.append((job, indices)) or one_by_one(job, indices))
    episodes, noise, methods = 7, (0.5, 2.0), ("paper", "robust", "comparative")
    evaluate(episodes=episodes, noise=noise, methods=methods, seed=4, guard=guard, faults="mild", out=tmp_path,
             workers=1, progress=False)
    lines = (tmp_path / "episodes.jsonl").read_text().splitlines()
    assert len(lines) == episodes * len(noise) * len(methods) and CHUNK_MAX >= 2
    got = {(r["index"], r["method"], r["noise_mN"]): r for r in map(json.loads, lines)}
    for (i, m, n), rec in got.items():
        want = _record_of_run_episode(4, i, m, n, guard, "mild")
        assert json.dumps(rec) == json.dumps(want), (i, m, n)       # same keys, order and values
    faults = {r["fault"] for r in got.values()}
    assert {"dropout", "blocked"} <= faults
    errors = [r for r in got.values() if r["error"]]
    if guard:
        assert not errors and all("guard_held_steps" in r for r in got.values())
    else:
        assert errors and all(r["fault"] == "dropout" and r["error"].startswith("PlannerInputError")
                              for r in errors)
        assert len(errors) < len(got)                              # the others of its chunk kept
        if split:       # only the episodes with a dropout ran alone
            assert {(i, j["method"], j["noise"]) for j, ix in alone for i in ix} == \
                {k for k, r in got.items() if r["fault"] == "dropout"}
        else:           # whole chunks fell back
            assert any(ix == j["indices"] and len(ix) > 1 for j, ix in alone)
    if guard:
        assert not alone


def test_chunks_cover_the_todo_once_one_method_and_level_each():
    from comanip.evaluate import CHUNK_MAX, _chunks
    methods, noise = ("paper", "robust"), (0.05, 2.0)
    todo = [{"index": i, "method": m, "noise": n, "seed": 0} for i in range(1000) for n in noise for m in methods
            if (i + len(m)) % 7]                                   # a resumed run: some done already
    for parallel in (1, 2):
        chunks = _chunks(todo, methods, noise, parallel)
        assert len(chunks) >= 8 * parallel and all(1 <= len(c["indices"]) <= CHUNK_MAX for c in chunks)
        assert all("index" not in c and c["seed"] == 0 for c in chunks)
        flat = sorted((i, c["method"], c["noise"]) for c in chunks for i in c["indices"])
        assert flat == sorted((j["index"], j["method"], j["noise"]) for j in todo)
        assert chunks[0]["indices"][0] <= 1 and chunks[-1]["indices"][-1] == 999   # in the order of the indices
    assert _chunks([], methods, noise, 2) == []


def test_process_workers_write_the_records_of_this_process(tmp_path):
    """--workers 2 (a chunk a process, one thread each) and --workers 1 (this process, threads) agree."""
    kw = dict(episodes=4, noise=(0.5,), methods=("robust", "comparative"), seed=2, guard=True, faults="mild",
              progress=False)
    evaluate(out=tmp_path / "one", workers=1, **kw)
    evaluate(out=tmp_path / "two", workers=2, **kw)
    a, b = (sorted((tmp_path / d / "episodes.jsonl").read_text().splitlines()) for d in ("one", "two"))
    assert len(a) == 8 and a == b
    assert (tmp_path / "one" / "summary.json").read_bytes() == (tmp_path / "two" / "summary.json").read_bytes()


def test_the_api_defaults_to_the_scenarios_own_sensor_as_the_cli_does(tmp_path):
    from comanip.evaluate import NANO43_QUANTUM_MN, evaluation_levels, scenario_levels
    noise, quantum = scenario_levels("cable-ur5e")
    assert noise not in (0.05, 0.5, 2.0) and quantum != NANO43_QUANTUM_MN   # else the test could not tell
    assert evaluation_levels("cable-ur5e") == ((noise,), quantum)
    assert evaluation_levels(None) == ((0.05, 0.5, 2.0), NANO43_QUANTUM_MN)
    assert evaluation_levels("cable-ur5e", 2, 0) == ((2.0,), 0.0)
    for levels in ([0.5, 2], (0.5, 2), range(1, 3), np.array([0.5, 2.0])):      # any iterable of levels
        assert evaluation_levels(None, levels)[0] == tuple(float(x) for x in levels)
    rows = evaluate(episodes=1, methods=("robust",), scenario="cable-ur5e", out=tmp_path, workers=1,
                    progress=False)
    assert [r["noise_mN"] for r in rows] == [pytest.approx(noise)]
    assert json.loads((tmp_path / "config.json").read_text())["quantum_mN"] == pytest.approx(quantum)


def test_the_printed_table_counts_in_whole_numbers_and_the_json_has_no_nan(tmp_path, capsys):
    """Counts print as counts, a median of no finished episode as '-', success as a percent,
    and summary.json is strict JSON (null where no episode finished)."""
    from comanip.evaluate import TABLE_COLUMNS, format_table
    row = {c: 0.0 for c in TABLE_COLUMNS}
    row.update(method="paper", noise_mN=2.0, episodes=500, success_rate=0.998, peak_max_mN=1555.4,
               steps_to_done_p50=float("nan"), slack_events=18791.0, guard_held_steps=270.0)
    cells = format_table([row]).splitlines()[2].strip("| ").split(" | ")
    got = dict(zip(TABLE_COLUMNS, cells))
    assert got["slack_events"] == "18791" and got["guard_held_steps"] == "270" and got["episodes"] == "500"
    assert got["steps_to_done_p50"] == "-" and got["success_rate"] == "99.8 %" and got["peak_max_mN"] == "1555.4"
    # an evaluation where no episode finishes: its median is null in summary.json
    assert main(["evaluate", "--episodes", "1", "--noise", "2", "--methods", "paper", "--workers", "1",
                 "--no-progress", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr()
    assert "not_done" in out.out and "totals over the episodes" in out.out and "episodes:" not in out.err
    rows = json.loads((tmp_path / "summary.json").read_text(),
                      parse_constant=lambda c: pytest.fail(f"summary.json holds {c}"))
    assert rows[0]["steps_to_done_p50"] is None and rows[0]["not_done"] == 1


def test_success_is_100_percent_only_when_every_episode_succeeded():
    from comanip.evaluate import TABLE_COLUMNS, format_table
    def cell(rate):
        row = {c: 0.0 for c in TABLE_COLUMNS}
        row.update(method="robust", success_rate=rate)
        return dict(zip(TABLE_COLUMNS, format_table([row]).splitlines()[2].strip("| ").split(" | ")))["success_rate"]
    assert [cell(r) for r in (1.0, 0.9995, 0.998, 0.0004, 0.0)] == ["100 %", "99.9 %", "99.8 %", "0.1 %", "0 %"]


def test_an_evaluation_bigger_than_its_bound_is_refused_before_anything_runs(tmp_path):
    from comanip.config import ConfigError
    from comanip.evaluate import EPISODES_MAX
    with pytest.raises(ConfigError, match="is more than the"):
        evaluate(episodes=EPISODES_MAX // 3 + 1, noise=(0.05, 0.5, 2.0), methods=("robust",), out=tmp_path / "e")
    assert not (tmp_path / "e").exists()
