"""comanip tune: a real SQLite study, a kill -9 in the middle and a resume, and the parameter file."""

from __future__ import annotations

import contextlib
import os
import sqlite3
import signal
import subprocess
import sys
import time

import optuna
import pytest
from optuna.trial import TrialState

from comanip.planners.params import default_params, load_params
from comanip.tune import objective, search_space, tune, tuning_scenarios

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


def test_killed_tune_resumes_to_the_target_without_losing_trials(tmp_path):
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
    done = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=120)
    assert done.returncode == 0, done.stdout + done.stderr
    after = _complete(storage, "k")
    assert len(after) == target
    for number, value in before.items():                     # nothing finished before the kill is lost
        assert after[number] == value
    assert "default" in done.stdout and "best" in done.stdout
    load_params(tmp_path / "k.toml")


def test_tune_without_optuna_says_which_extra_in_one_line(monkeypatch, capsys):
    import sys

    from comanip.cli import main
    monkeypatch.setitem(sys.modules, "optuna", None)      # import optuna now raises ImportError
    assert main(["tune", "--trials", "1", "--storage", "memory", "--no-progress"]) == 2
    assert capsys.readouterr().err.strip() == ("comanip: comanip tune needs optuna: install the extra 'tune' "
                                                "(pip install -e '.[tune]' in a checkout)")
