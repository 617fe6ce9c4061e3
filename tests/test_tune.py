"""comanip tune: a real SQLite study, a kill -9 in the middle and a resume, and the parameter file;
a guarded study over evaluate's episodes with faults; bad options are one line."""

from __future__ import annotations

import contextlib
import os
import sqlite3
import signal
import subprocess
import sys
import time
import tomllib

import optuna
import pytest
from optuna.trial import TrialState

from comanip.evaluate import random_scenario
from comanip.planners import PlannerInputError
from comanip.planners.params import default_params, load_params
from comanip.tune import evaluate_params, objective, search_space, tune, tuning_scenarios

optuna.logging.set_verbosity(optuna.logging.WARNING)


def _complete(storage, name):
    study = optuna.load_study(study_name=name, storage=storage)
    return {t.number: t.value for t in study.get_trials(states=(TrialState.COMPLETE,))}


def _complete_count(db, name) -> int:
    """Complete trials of study ``name`` in the SQLite file ``db``, read-only: it never creates
    the schema (``optuna.load_study`` would, racing the process that is creating it); 0 while
    the file, its tables or the study are not there yet, or while it is locked."""
    try:
        with contextlib.closing(sqlite3.connect(f"file:{db}?mode=ro", uri=True, timeout=0.1)) as con:
            return con.execute("SELECT COUNT(*) FROM trials JOIN studies USING (study_id) "
                               "WHERE studies.study_name = ? AND trials.state = 'COMPLETE'", (name,)).fetchone()[0]
    except sqlite3.Error:
        return 0


def test_a_sqlite_study_runs_and_writes_a_parameter_file(tmp_path):
    storage = f"sqlite:///{tmp_path / 'study.db'}"
    out = tmp_path / "best.toml"
    res = tune(trials=4, storage=storage, study_name="t", n_random=2, seed=3, max_steps=120, workers=1,
               out=out, progress=False)
    assert res.n_trials == 4 and len(_complete(storage, "t")) == 4
    p = load_params(out)                                   # what comanip paper/evaluate --params read
    assert p == res.best_params
    assert res.best_value <= res.default_value             # trial 0 is the defaults
    study = optuna.load_study(study_name="t", storage=storage)
    assert study.trials[0].user_attrs.get("defaults") is True
    assert study.trials[0].value == pytest.approx(res.default_value)
    # asking for more continues the same study
    res2 = tune(trials=6, storage=storage, study_name="t", n_random=2, seed=3, max_steps=120, workers=1,
                progress=False)
    assert res2.n_trials == 6
    # the study remembers its scenario set: another one is refused
    with pytest.raises(ValueError):
        tune(trials=7, storage=storage, study_name="t", n_random=5, seed=3, max_steps=120, workers=1,
             progress=False)


def test_objective_is_lexicographic_in_success_then_force():
    scen = tuning_scenarios(1, seed=0, max_steps=100)
    import numpy as np
    base = {"success": np.array([1.0, 0.0]), "peak_force_mN": np.array([400.0, 400.0]),
            "steps": np.array([100.0, 100.0])}
    j, parts = objective(base, scen)
    better = dict(base, success=np.array([1.0, 1.0]), peak_force_mN=np.array([499.0, 499.0]))
    assert objective(better, scen)[0] < j                 # one more success beats a higher force
    lower = dict(base, peak_force_mN=np.array([300.0, 300.0]), steps=np.array([10.0, 10.0]))
    assert objective(lower, scen)[0] < j
    assert parts["success_rate"] == 0.5
    assert set(search_space("comparative")) < set(search_space("proposed"))
    fields = {k.split(".", 1)[1] for k in search_space("proposed")}
    assert fields <= set(vars(default_params().leader)) | set(vars(default_params().follower))


def test_killed_tune_resumes_to_the_target_without_losing_trials(tmp_path, capsys):
    db = tmp_path / "kill.db"
    storage = f"sqlite:///{db}"
    target = 16
    cmd = [sys.executable, "-m", "comanip.cli", "tune", "--trials", str(target), "--storage", storage,
           "--study", "k", "--scenarios", "2", "--seed", "1", "--max-steps", "100", "--workers", "1",
           "--out", str(tmp_path / "k.toml"), "--no-progress"]
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=env)
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and proc.poll() is None and _complete_count(db, "k") < 3:
            time.sleep(0.02)
        assert proc.poll() is None, "tune finished before it could be killed: " + proc.stdout.read().decode()[-2000:]
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == -signal.SIGKILL
    before = _complete(storage, "k")
    assert 3 <= len(before) < target
    from comanip.cli import main
    assert main(cmd[3:]) == 0                                 # the resume, in this process
    after = _complete(storage, "k")
    assert len(after) == target
    for number, value in before.items():                     # nothing finished before the kill is lost
        assert after[number] == value
    out = capsys.readouterr().out
    assert "default" in out and "best" in out
    load_params(tmp_path / "k.toml")


def test_tune_without_optuna_says_which_extra_in_one_line(monkeypatch, capsys):
    import sys

    from comanip.cli import main
    monkeypatch.setitem(sys.modules, "optuna", None)      # import optuna now raises ImportError
    assert main(["tune", "--trials", "1", "--storage", "memory", "--no-progress"]) == 2
    assert capsys.readouterr().err.strip() == ("comanip: comanip tune needs optuna: install the extra 'tune' "
                                                "(pip install -e '.[tune]' in a checkout)")


def test_a_guarded_study_with_faults_runs_and_records_them(tmp_path):
    storage = f"sqlite:///{tmp_path / 'g.db'}"
    out = tmp_path / "g.toml"
    # seed 5: random0 has a dropout, which the unguarded planners refuse; the guard holds through it
    assert random_scenario(5, 0, 0.5, faults="mild")[1] == "dropout"
    scen = tuning_scenarios(2, seed=5, max_steps=120, faults="mild")
    assert scen[1].faults == random_scenario(5, 0, 0.5, faults="mild")[0].faults != scen[0].faults
    with pytest.raises(PlannerInputError):
        evaluate_params(default_params(), scen, guard=False)
    res = tune(trials=3, storage=storage, study_name="g", n_random=2, seed=5, max_steps=120, workers=1,
               out=out, progress=False, guard=True, faults="mild")
    assert res.n_trials == 3 and len(_complete(storage, "g")) == 3
    assert res.best_value <= res.default_value
    # the defaults' objective is the guarded one on the faulted episodes
    assert res.default_value == pytest.approx(evaluate_params(default_params(), scen, guard=True)[0])
    assert load_params(out) == res.best_params
    meta = tomllib.loads(out.read_text())["meta"]
    assert meta["guard"] is True and meta["faults"] == "mild"
    assert meta["noise_mN"] == 0.5 and meta["quantum_mN"] == 7.8125
    assert (meta["scenarios"], meta["seed"], meta["max_steps"], meta["trials"]) == (2, 5, 120, 3)
    assert meta["default_objective"] == pytest.approx(res.default_value)
    assert "guard on" in res.report() and "faults mild" in res.report()
    # the study remembers the guard, the faults and the noise: a resume with others is refused
    for other in ({"guard": True, "faults": "none"}, {"guard": True, "faults": "mild", "noise_mN": 0.05},
                  {"guard": True, "faults": "mild", "quantum_mN": 0.0}):
        with pytest.raises(ValueError, match="use another --study"):
            tune(trials=4, storage=storage, study_name="g", n_random=2, seed=5, max_steps=120, workers=1,
                 progress=False, **other)
    assert len(_complete(storage, "g")) == 3
    with pytest.raises(ValueError, match="--faults mild needs --guard"):
        tune(trials=4, storage=storage, study_name="g", n_random=2, seed=5, max_steps=120, workers=1,
             progress=False, faults="mild")


@pytest.mark.parametrize("argv, message", [
    (["--faults", "bad"], "--faults must be one of none, mild, got 'bad'"),
    (["--noise", "-1"], "--noise must be finite and >= 0 mN, got -1.0"),
    (["--noise", "abc"], "--noise must be a number of mN, got 'abc'"),
    (["--quantum", "nan"], "--quantum must be finite and >= 0 mN, got nan"),
    (["--faults", "mild"], "--faults mild needs --guard"),
])
def test_bad_scenario_options_are_one_line_before_any_trial(tmp_path, capsys, argv, message):
    from comanip.cli import main
    db = tmp_path / "never.db"
    assert main(["tune", "--trials", "1", "--storage", f"sqlite:///{db}", "--out", str(tmp_path / "x.toml"),
                 "--no-progress", *argv]) == 2
    out, err = capsys.readouterr()
    assert out == "" and err.count("\n") == 1 and err.startswith("comanip: ") and "Traceback" not in err
    assert message in err
    assert not db.exists()


def _my_bench(path, stiffness=40.0):
    """The shipped paper scenario with another wire: a user's own bench."""
    from importlib import resources
    text = resources.files("comanip.scenarios").joinpath("paper.toml").read_text()
    text = text.replace("stiffness = 69.3", f"stiffness = {stiffness}", 1)
    path.write_text(text.replace('name = "paper"', 'name = "mybench"') + "\n")
    from comanip.scenarios import load_scenario
    s = load_scenario(path)
    assert s.wire.stiffness == stiffness
    return s


def test_tuning_scenarios_around_a_users_scenario_keep_its_wire_and_sensor(tmp_path):
    mine = _my_bench(tmp_path / "mybench.toml")
    scen = tuning_scenarios(3, seed=1, base=tmp_path / "mybench.toml", max_steps=100)
    assert scen[0].wire == mine.wire and scen[0].leader.goal_um == mine.leader.goal_um
    for s in scen[1:]:                                     # drawn around it, as evaluate --scenario
        assert s.wire.stiffness == 40.0 and s.sensor.samples == mine.sensor.samples
        assert s.leader.goal_um != mine.leader.goal_um
    paper = tuning_scenarios(3, seed=1, max_steps=100)     # no base: paper and evaluate's own episodes
    assert [s.wire.stiffness for s in paper] == [69.3] * 4


def test_tune_scenario_file_from_the_command_line_and_its_resume(tmp_path, capsys):
    from comanip.cli import main
    path = tmp_path / "mybench.toml"
    mine = _my_bench(path)
    db, out = tmp_path / "t.db", tmp_path / "tuned.toml"
    head = ["tune", "--scenario", str(path), "--storage", f"sqlite:///{db}", "--max-steps", "80", "--no-progress",
            "--scenarios", "1", "--out", str(out)]
    assert main([*head, "--trials", "2"]) == 0
    report = capsys.readouterr().out
    assert "scenarios: mybench + 1 random" in report
    meta = tomllib.loads(out.read_text())["meta"]
    noise, quantum = mine.sensor.noise_mN / mine.sensor.samples ** 0.5, mine.sensor.quantum_mN
    assert meta["scenario"] == "mybench" and meta["trials"] == 2
    assert (meta["noise_mN"], meta["quantum_mN"]) == pytest.approx((noise, quantum))   # its own sensor's
    assert main([*head, "--trials", "3"]) == 0             # the same settings resume
    capsys.readouterr()
    assert main([*head[:-4], "--scenarios", "2", "--out", str(out), "--trials", "4"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--scenarios was 1, now 2" in err and "use another --study" in err
    path.write_text(path.read_text().replace("stiffness = 40.0", "stiffness = 41.0"))
    assert main([*head, "--trials", "4"]) == 2              # the file was edited: another scenario
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--scenario file's content changed" in err
    assert len(_complete(f"sqlite:///{db}", "comanip")) == 3


def test_a_scenario_whose_sensor_drops_readings_needs_the_guard(capsys):
    from comanip.cli import main
    assert main(["tune", "--scenario", "fault-dropout", "--storage", "memory", "--trials", "1",
                 "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--scenario fault-dropout: its sensor drops readings" in err
    assert "needs --guard" in err


def test_tuning_scenarios_draw_at_the_base_scenarios_own_sensor_unless_told():
    """The Python API defaults as ``tune --scenario`` does: the base's reading noise and counts."""
    from comanip.evaluate import NANO43_QUANTUM_MN, scenario_levels
    own = scenario_levels("cable-ur5e")
    assert own[0] != 0.5 and own[1] != NANO43_QUANTUM_MN    # else the test could not tell
    for s in tuning_scenarios(2, seed=3, base="cable-ur5e")[1:]:
        assert scenario_levels(s) == pytest.approx(own)
    for s in tuning_scenarios(2, seed=3, base="cable-ur5e", noise_mN=0.5, quantum_mN=0.0)[1:]:
        assert scenario_levels(s) == pytest.approx((0.5, 0.0))
    for s in tuning_scenarios(2, seed=3)[1:]:              # no base: evaluate's paper episodes at 0.5 mN
        assert scenario_levels(s) == pytest.approx((0.5, NANO43_QUANTUM_MN))


def test_tune_takes_the_paper_as_the_proposed_method(tmp_path, capsys):
    """``--method paper`` is ``proposed``, as for ``run`` and ``evaluate``."""
    from comanip.cli import main
    assert main(["tune", "--trials", "1", "--storage", "memory", "--scenarios", "0", "--max-steps", "50",
                 "--method", "paper", "--no-progress", "--out", str(tmp_path / "p.toml")]) == 0
    load_params(tmp_path / "p.toml")
    from comanip.config import ConfigError
    from comanip.tune import tune
    with pytest.raises(ConfigError, match="unknown method 'nope'"):
        tune(trials=1, storage=None, method="nope", progress=False)
