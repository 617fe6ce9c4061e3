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


@pytest.mark.parametrize("bad, says", [
    (["--workers", "-3"], "--workers"), (["--workers", "0"], "--workers"), (["--seed", "-1"], "--seed"),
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
