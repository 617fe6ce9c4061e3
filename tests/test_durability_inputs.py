"""Bad options of `comanip evaluate`, `tune` and `paper`: one line on stderr and exit 2, before any work."""

from __future__ import annotations

import sys

import pytest

import comanip.evaluate
from comanip.cli import main


def _one_line(capsys) -> str:
    err = capsys.readouterr().err
    assert err.startswith("comanip: ") and err.count("\n") == 1, err
    return err


@pytest.fixture
def no_episodes(monkeypatch):
    """Any episode run fails the test: the error must come before."""
    def run_one(job):
        raise AssertionError("an episode ran")
    monkeypatch.setattr(comanip.evaluate, "run_one", run_one)


EVALUATE = ["evaluate", "--episodes", "1", "--noise", "0.5", "--methods", "comparative"]


HUGE = str(10 ** 30)


@pytest.mark.parametrize("bad, says", [
    (["--workers", "-3"], "--workers"), (["--workers", "0"], "--workers"), (["--seed", "-1"], "--seed"),
    (["--workers", HUGE], "--workers"), (["--workers", "100000"], "--workers"), (["--seed", HUGE], "--seed"),
    (["--episodes", HUGE], "--episodes"), (["--methods", ""], "--methods"), (["--methods", ","], "--methods"),
    (["--quantum", "1e308"], "--quantum"),
])
def test_evaluate_refuses(tmp_path, capsys, no_episodes, bad, says):
    assert main([*EVALUATE, "--out", str(tmp_path / "ev"), *bad]) == 2
    assert says in _one_line(capsys)


@pytest.mark.parametrize("where", ["file", "under a file"])
def test_evaluate_refuses_an_out_it_cannot_write_before_any_episode(tmp_path, capsys, no_episodes, where):
    (tmp_path / "f").write_text("not a folder")
    out = tmp_path / "f" if where == "file" else tmp_path / "f" / "ev"
    assert main([*EVALUATE, "--workers", "1", "--out", str(out)]) == 2
    assert "--out" in _one_line(capsys)
    assert (tmp_path / "f").read_text() == "not a folder"


def test_evaluate_scheduler_without_dask_names_the_extra(tmp_path, capsys, monkeypatch, no_episodes):
    monkeypatch.setitem(sys.modules, "dask.distributed", None)       # import dask.distributed fails
    assert main([*EVALUATE, "--out", str(tmp_path / "ev"), "--scheduler", "tcp://127.0.0.1:1"]) == 2
    assert "the extra 'dask'" in _one_line(capsys)
    assert not (tmp_path / "ev" / "episodes.jsonl").exists()


def test_no_scheduler_at_the_address_is_one_line():
    from comanip.config import ConfigError
    from comanip.executors import DaskExecutor
    with pytest.raises(ConfigError, match="--scheduler tcp://127.0.0.1:1") as info:
        DaskExecutor("tcp://127.0.0.1:1", timeout_s=0.2)
    assert "\n" not in str(info.value)


TUNE = ["tune", "--trials", "1", "--scenarios", "0", "--max-steps", "50", "--workers", "1", "--no-progress"]


@pytest.mark.parametrize("bad, says", [
    (["--trials", "0"], "--trials"), (["--trials", "-1"], "--trials"), (["--seed", "-1"], "--seed"),
    (["--workers", "0"], "--workers"), (["--seeds-per-scenario", "0"], "--seeds-per-scenario"),
    (["--max-steps", "0"], "--max-steps"), (["--scenarios", "-2"], "--scenarios"),
    (["--seed", HUGE], "--seed"), (["--workers", HUGE], "--workers"), (["--trials", HUGE], "--trials"),
    (["--scenarios", HUGE], "--scenarios"), (["--seeds-per-scenario", HUGE], "--seeds-per-scenario"),
    (["--scenarios", "1000", "--seeds-per-scenario", "5000"], "--scenarios and --seeds-per-scenario"),
])
def test_tune_refuses(tmp_path, capsys, bad, says):
    db = tmp_path / "t.db"
    assert main([*TUNE, "--storage", f"sqlite:///{db}", "--out", str(tmp_path / "t.toml"), *bad]) == 2
    assert says in _one_line(capsys)
    assert not db.exists()


def test_tune_makes_the_folder_of_its_sqlite_file(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main([*TUNE, "--storage", "sqlite:///runs/t.db", "--out", "runs/t.toml"]) == 0
    assert (tmp_path / "runs" / "t.db").stat().st_size > 0 and (tmp_path / "runs" / "t.toml").exists()
    assert "(sqlite:///runs/t.db)" in capsys.readouterr().out


def test_tune_storage_it_cannot_open_is_one_line(tmp_path, capsys):
    (tmp_path / "f").write_text("")
    assert main([*TUNE, "--storage", f"sqlite:///{tmp_path / 'f' / 't.db'}",
                 "--out", str(tmp_path / "t.toml")]) == 2
    assert "--storage" in _one_line(capsys)
    assert main([*TUNE, "--storage", "nonsense", "--out", str(tmp_path / "t.toml")]) == 2
    assert "--storage nonsense" in _one_line(capsys)


@pytest.mark.parametrize("where", ["folder", "under a file"])
def test_tune_checks_its_out_before_the_trials(tmp_path, capsys, monkeypatch, where):
    import comanip.tune
    monkeypatch.setattr(comanip.tune, "tune", lambda **kw: pytest.fail("trials ran"))
    (tmp_path / "f").write_text("")
    out = tmp_path if where == "folder" else tmp_path / "f" / "t.toml"
    assert main([*TUNE, "--storage", "memory", "--out", str(out)]) == 2
    assert "--out" in _one_line(capsys)


def test_tune_in_memory_says_so(tmp_path, capsys):
    assert main([*TUNE, "--storage", "memory", "--out", str(tmp_path / "t.toml")]) == 0
    out = capsys.readouterr().out
    assert out.startswith("study 'comanip' (in memory, not kept): 1 complete trials") and "None" not in out


@pytest.mark.parametrize("bad, says", [
    (["--seeds", "-1"], "--seeds"), (["--seeds", "0"], "--seeds"), (["--seed", "-1"], "--seed"),
    (["--seeds", HUGE], "--seeds"),
])
def test_paper_refuses(tmp_path, capsys, bad, says):
    assert main(["paper", "--no-figures", "--out", str(tmp_path / "p"), *bad]) == 2
    assert says in _one_line(capsys)
    assert not (tmp_path / "p").exists()


def test_paper_refuses_an_out_that_is_a_file(tmp_path, capsys):
    (tmp_path / "f").write_text("x")
    assert main(["paper", "--no-figures", "--out", str(tmp_path / "f")]) == 2
    assert "--out" in _one_line(capsys)


def test_paper_lists_every_file_it_writes(tmp_path, capsys):
    assert main(["paper", "--no-figures", "--out", str(tmp_path)]) == 0
    line = capsys.readouterr().out.strip().splitlines()[-1]
    written = sorted(p.name for p in tmp_path.iterdir())
    assert written == ["comparative.csv", "comparative.json", "metrics.json", "proposed.csv", "proposed.json"]
    assert all(name in line for name in written), line



@pytest.mark.parametrize("noise", ["0.5,,1", "1e308", ","])
def test_evaluate_noise_levels_are_numbers_within_range_in_one_line(capsys, noise):
    with pytest.raises(SystemExit) as exit_:
        main([*EVALUATE[:3], "--noise", noise])
    err = capsys.readouterr().err
    assert exit_.value.code == 2 and err.count("\n") == 1 and err.startswith("comanip evaluate: argument --noise"), err


def test_a_flag_argparse_refuses_is_one_line_naming_it(capsys):
    with pytest.raises(SystemExit) as exit_:
        main(["tune", "--method", "nope"])
    err = capsys.readouterr().err
    assert exit_.value.code == 2 and err.count("\n") == 1
    assert err.startswith("comanip tune: argument --method: invalid choice: 'nope'") and "comanip tune --help" in err


def test_paper_out_may_not_be_empty(capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(["paper", "--no-figures", "--out", ""]) == 2
    assert "--out" in _one_line(capsys) and not list(tmp_path.iterdir())


@pytest.mark.parametrize("argv", [["scenarios", "/dev/zero"], ["run", "--scenario", "/dev/zero"],
                                  ["run", "--params", "/dev/zero"], ["agent", "leader", "--ports-file", "/dev/zero"],
                                  ["plot", "--leader-log", "/dev/zero"]])
def test_an_endless_file_is_read_no_further_than_its_limit(capsys, argv):
    """/dev/zero given as a file: a bounded read and one line, not all of memory."""
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "/dev/zero" in err and ("larger than" in err or "longer than" in err), err


def test_a_bad_params_file_is_one_line_before_a_bench_or_an_agent_starts(tmp_path, capsys):
    bad = tmp_path / "p.toml"
    bad.write_text("[leader]\nk_dF = nan\n")
    for argv in (["bench", "--duration", "1"], ["demo", "--out", str(tmp_path / "d")],
                 ["agent", "leader", "--sensor-port", "1", "--stage-port", "1"]):
        assert main([*argv, "--params", str(bad)]) == 2
        assert "k_dF: must be finite" in _one_line(capsys)
    assert not (tmp_path / "d").exists()


@pytest.mark.parametrize("host", ["::1", "192.0.2.1"])   # no DNS: an IPv6 literal, an address not ours
def test_a_host_the_bench_cannot_listen_on_is_one_line(capsys, host):
    assert main(["bench", "--duration", "1", "--host", host]) == 2
    assert "--host" in _one_line(capsys)


def test_a_plot_log_line_that_is_no_record_is_one_line(tmp_path, capsys):
    (tmp_path / "leader.jsonl").write_text('{"a": 1}\n[1, 2]\n')
    assert main(["plot", "--leader-log", str(tmp_path / "leader.jsonl"), "--out", str(tmp_path / "r.png")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("comanip plot: ") and "line 2 is not a log record" in err and err.count("\n") == 1
    assert main(["plot", "--leader-log", str(tmp_path / "leader.jsonl"), "--set", "wire.stiffness=nan"]) == 2
    assert "--set: give --scenario too" in _one_line(capsys)


def test_a_calibration_path_that_is_no_file_is_one_line(capsys):
    assert main(["sensor", "--port", "9", "--calibration", "/nonexistent/netft.xml"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "/nonexistent/netft.xml: no such file" in err, err


@pytest.mark.parametrize("argv, says", [(["run", "--set-file", ""], "--set-file"), (["run", "--params", ""], "--params"),
                                        (["agent", "leader", "--sensor-port", "1", "--stage-url", ""], "--stage-url")])
def test_an_empty_name_is_one_line_naming_the_flag(capsys, argv, says):
    assert main(argv) == 2
    assert _one_line(capsys).startswith(f"comanip: {says}")


def test_a_storage_without_its_database_driver_is_one_line(tmp_path, capsys):
    assert main([*TUNE, "--storage", "mysql://nobody@127.0.0.1:1/x", "--out", str(tmp_path / "t.toml")]) == 2
    assert _one_line(capsys).startswith("comanip: --storage mysql://")


def test_an_unknown_flag_is_named_by_its_own_command_in_one_line(capsys):
    with pytest.raises(SystemExit) as exit_:
        main(["run", "--bogus"])
    err = capsys.readouterr().err
    assert exit_.value.code == 2 and err == "comanip run: unrecognized arguments: --bogus (see comanip run --help)\n"
