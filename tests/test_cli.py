"""The command line: a bad scenario file, ``--set``, ``--seed`` or ``--out`` is one line on stderr
and exit 2 before anything runs; a failed episode says which criterion failed; counts print as
whole numbers; output to a reader that went away ends quietly."""

import os
import subprocess
import sys

import pytest

import comanip.commands.run as run_command
from comanip.cli import main
from comanip.commands._common import metrics_table

DEEP = "x = " + "[" * 5000 + "1" + "]" * 5000 + "\n"


def one_line_error(capsys) -> str:
    out, err = capsys.readouterr()
    assert out == ""
    assert err.startswith("comanip: ") and err.endswith("\n") and err.count("\n") == 1, err
    assert "Traceback" not in err
    return err


@pytest.fixture
def no_episode(monkeypatch):
    """Fail the test if ``comanip run`` starts an episode."""
    def refuse(*args, **kwargs):
        raise AssertionError("the episode ran")
    monkeypatch.setattr(run_command, "run_episode", refuse)


@pytest.mark.parametrize("name, content, message", [
    ("binary.toml", b"\xff\xfe\x00\x01binary", "not a text file"),
    ("latin1.toml", "description = 'caf\xe9'\n".encode("latin-1"), "not UTF-8"),
    ("deep.toml", DEEP.encode(), "nested too deeply"),
    ("folder.toml", None, "is a folder"),
])
def test_unreadable_scenario_files_are_one_line(tmp_path, capsys, no_episode, name, content, message):
    path = tmp_path / name
    if content is None:
        path.mkdir()
    else:
        path.write_bytes(content)
    for argv in (["run", "--scenario", str(path)], ["scenarios", str(path)]):
        assert main(argv) == 2
        assert message in one_line_error(capsys)


@pytest.mark.parametrize("value, message", [
    ("sensor.bias_mN=" + "[" * 5000, "--set sensor.bias_mN: nested too deeply"),
    ("wire.stiffness=1e-200", "wire.stiffness: must be at least"),
    ("wire.stiffness=10" + "0" * 400, "wire.stiffness: must be at most"),
    ("leader.goal_um=[1e300, 0, 0]", "leader.goal_um[0]: must be at most"),
    ("seed=99999999999999999999999", "seed: must be at most"),
    ("=3", "--set =3: expected KEY=VALUE"),
])
def test_bad_set_values_are_one_line(capsys, no_episode, value, message):
    assert main(["run", "--set", value]) == 2
    assert message in one_line_error(capsys)


@pytest.mark.parametrize("seed", ["-1", str(2**63)])
def test_bad_seed_is_one_line_before_the_episode(capsys, no_episode, seed):
    assert main(["run", "--seed", seed]) == 2
    assert "--seed: a seed must be within 0..9223372036854775807" in one_line_error(capsys)


def test_out_that_is_a_file_is_refused_before_the_episode(tmp_path, capsys, no_episode):
    a_file = tmp_path / "taken"
    a_file.write_text("not a folder")
    assert main(["run", "--out", str(a_file)]) == 2
    assert "is a file, not a folder" in one_line_error(capsys)
    assert main(["run", "--out", str(a_file / "sub")]) == 2      # a folder under a file: unwritable
    assert "cannot write there" in one_line_error(capsys)
    assert a_file.read_text() == "not a folder"


def test_a_failed_episode_says_which_criterion_failed(capsys):
    assert main(["run", "--set", "max_steps=60"]) == 1
    out, err = capsys.readouterr()
    assert "success (1 = yes)" in out
    assert err.count("\n") == 1 and err.startswith("comanip: the episode did not succeed: ")
    assert "not both done within 60 steps" in err and "um from its goal > 1 um" in err


def test_counts_print_as_whole_numbers(capsys, tmp_path):
    assert main(["run", "--out", str(tmp_path / "new" / "folder")]) == 0
    out, err = capsys.readouterr()
    assert err == ""
    lines = out.splitlines()
    assert lines[0] == "scenario 'paper', seed 0"
    assert lines[11] == "(success: both done, final force error <= 10 mN, leader within 1 um of its goal, no force above 500 mN)"
    rows = {line[:45].strip(): line[45:].split() for line in lines[2:11]}
    assert rows["peak force (mN)"] == ["248.09"]                   # measurements keep two decimals
    assert rows["slack events"] == ["2"] and rows["success (1 = yes)"] == ["1"]
    assert rows["steps until both done"] == ["273"] and rows["steps above max_force"] == ["0"]
    assert (tmp_path / "new" / "folder" / "paper-proposed.csv").is_file()


def test_metrics_table_counts_and_measurements():
    table = metrics_table({"a": {"slack_events": 3.0, "success": 0.0, "done_step": float("nan"),
                                 "peak_force_mN": 12.0, "settle_step": 2.5}})
    lines = {line[:45].strip(): line[45:].strip() for line in table.splitlines()[1:]}
    assert lines["slack events"] == "3" and lines["success (1 = yes)"] == "0"
    assert lines["steps until both done"] == "never" and lines["peak force (mN)"] == "12.00"
    assert lines["steps until |F - F_d| stays within 10 %"] == "2.50"      # not a whole number: as is


def test_output_to_a_reader_that_went_away_ends_quietly():
    """`comanip scenarios paper | head`: the reader closes the pipe; no traceback, and the
    exit status of a writer ended by a broken pipe (141)."""
    read_end, write_end = os.pipe()
    os.close(read_end)                                    # the reader is gone before a byte
    try:
        p = subprocess.run([sys.executable, "-m", "comanip.cli", "scenarios", "paper"], stdout=write_end,
                           stderr=subprocess.PIPE, text=True, timeout=60)
    finally:
        os.close(write_end)
    assert p.stderr == "" and p.returncode == 141


def test_a_broken_pipe_that_is_not_the_output_is_not_hidden(monkeypatch):
    """A socket's broken pipe (a stage server gone) is an error: main does not swallow it."""
    import comanip.cli as cli

    def run(args):
        raise BrokenPipeError(32, "Broken pipe")

    monkeypatch.setattr("comanip.commands.scenarios.run", run)
    monkeypatch.setattr(cli, "_stdout_reader_gone", lambda: False, raising=False)
    with pytest.raises(BrokenPipeError):
        main(["scenarios"])


def test_a_compile_at_a_terminal_says_so_once(monkeypatch, capsys):
    """A cold cache compiles for a minute: at a terminal the CLI says so, once; a kernel
    already compiled (or loaded from the cache) says nothing; after the command, nothing."""
    import numba
    if numba.config.DISABLE_JIT:
        pytest.skip("no compiling as plain Python")
    import comanip.cli as cli
    monkeypatch.setattr(sys.stderr, "isatty", lambda: True)
    with cli.compile_note():
        first = numba.njit(lambda x: x + 1)
        second = numba.njit(lambda x: x * 2)
        assert first(1) == 2 and second(2) == 4 and first(5) == 6
    err = capsys.readouterr().err
    assert err.count("compiling the engine") == 1 and err.count("\n") == 1
    assert numba.njit(lambda x: x - 1)(1) == 0             # the listener went with the context
    assert capsys.readouterr().err == ""


def test_no_compile_note_when_stderr_is_no_terminal(monkeypatch, capsys):
    import numba

    import comanip.cli as cli
    monkeypatch.setattr(sys.stderr, "isatty", lambda: False)
    with cli.compile_note():
        if not numba.config.DISABLE_JIT:
            assert numba.njit(lambda x: x + 3)(1) == 4
    assert capsys.readouterr().err == ""


def test_a_closed_stdout_is_no_traceback(monkeypatch, capsys):
    monkeypatch.setattr(sys, "stdout", None)                # `comanip scenarios >&-`
    assert main(["scenarios", "paper"]) == 0
    assert "Traceback" not in capsys.readouterr().err


def test_a_scenario_given_as_params_says_to_give_it_as_scenario(capsys):
    from importlib import resources
    with resources.as_file(resources.files("comanip.scenarios").joinpath("paper.toml")) as path:
        assert main(["run", "--params", str(path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "a scenario (it has a [wire] table), not a parameter file" in err
    assert "--scenario" in err


@pytest.mark.parametrize("argv, missing", [
    (["--stage-url", "/dev/null"], "give --ports-file, or --sensor-port:"),
    (["--stage-port", "5"], "give --ports-file, or --sensor-port:"),
    ([], "give --ports-file, or --sensor-port and --stage-port (or --stage-url):"),
    (["--sensor-port", "5"], "give --ports-file, or --stage-port (or --stage-url):"),
])
def test_an_agent_without_its_sensor_or_stage_names_what_is_missing(capsys, argv, missing):
    pytest.importorskip("serial")
    assert main(["agent", "leader", *argv]) == 2             # a usage error, as every other
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and missing in err


def test_version(capsys):
    with pytest.raises(SystemExit) as exit_:
        main(["--version"])
    assert exit_.value.code == 0
    from comanip import __version__
    assert capsys.readouterr().out.strip() == f"comanip {__version__}"


def test_a_scaled_scenario_says_its_own_success_tolerances():
    from comanip.episode import success_tolerances
    from comanip.scenarios import load_scenario
    cable = load_scenario("cable-ur5e")                    # [scale] force 40, length 400
    assert success_tolerances(cable) == (400.0, 400.0) and success_tolerances(load_scenario("paper")) == (10.0, 1.0)


def test_a_shipped_scenario_prints_as_a_toml_file_that_loads_back(tmp_path, capsys, monkeypatch):
    from comanip.scenarios import load_scenario
    assert main(["scenarios", "paper-bench", "--toml"]) == 0
    path = tmp_path / "mine.toml"
    path.write_text(capsys.readouterr().out)
    mine, shipped = load_scenario(path).to_dict(), load_scenario("paper-bench").to_dict()
    assert mine.pop("name") == "mine" and shipped.pop("name") == "paper-bench" and mine == shipped
    (tmp_path / "mine.json").write_text("{}")
    monkeypatch.chdir(tmp_path)
    for name in ("mine.json", str(tmp_path / "mine.json")):         # any file is read as TOML
        assert main(["run", "--scenario", name]) == 2
        assert "mine.json: not valid TOML" in capsys.readouterr().err
    (tmp_path / "mine").write_text((tmp_path / "mine.toml").read_text())
    assert load_scenario("mine").to_dict() == {**mine, "name": "mine"}
