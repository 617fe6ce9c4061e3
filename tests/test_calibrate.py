"""``comanip calibrate``: the fits against values worked by hand, the procedure on the simulated bench
(recovery, the tare, the force limit, back at the start, every move through the guard), the
command's JSON and fragment, bad input, and an arm's own sensor and stage over loopback."""

import argparse
import json
import math

import numpy as np
import pytest

from comanip.calibrate import (JSON_KEYS, CalibrationError, CalibrationPlan, SimulatedArm, calibrate_scenario, fit_hinge,
                               fit_stiffness, fit_wire_vector)
from comanip.cli import main
from comanip.scenarios import load_scenario

QUICK = CalibrationPlan(repeats=1)


def one_line_error(capsys, prefix="comanip"):
    out, err = capsys.readouterr()
    assert out == ""
    assert err.startswith(prefix) and err.endswith("\n") and err.count("\n") == 1, err
    assert "Traceback" not in err
    return err


# --------------------------------------------------------------------------- the fits, by hand

def test_stiffness_fit_worked_by_hand():
    # e = 0, 1, 2 um; T = 1, 2.5, 3 mN: slope sum((e - 1)(T - 13/6)) / sum((e - 1)^2) = 2 / 2 = 1 mN/um,
    # intercept 13/6 - 1 = 7/6 mN; residuals -1/6, 1/3, -1/6; s^2 = (1/36 + 1/9 + 1/36) / 1 = 1/6;
    # var K = s^2 / sum((e - 1)^2) = 1/12.
    K, T0, cov, r = fit_stiffness([0.0, 1.0, 2.0], [1.0, 2.5, 3.0])
    assert K == pytest.approx(1.0) and T0 == pytest.approx(7 / 6)
    assert r == pytest.approx([-1 / 6, 1 / 3, -1 / 6])
    assert math.sqrt(cov[0, 0]) == pytest.approx(math.sqrt(1 / 12))
    K, T0, cov, r = fit_stiffness([-1.0, 0.0, 1.0, 2.0], [59.7, 129.0, 198.3, 267.6])   # exact: 69.3 mN/um
    assert K == pytest.approx(69.3) and T0 == pytest.approx(129.0) and cov[0, 0] == pytest.approx(0.0, abs=1e-18)


def test_stiffness_fit_refuses_steps_that_did_not_change_the_length():
    with pytest.raises(CalibrationError, match="did not change its length"):
        fit_stiffness([0.5, 0.5, 0.5], [10.0, 10.1, 9.9])


def test_wire_vector_fit_worked_by_hand():
    # The other end 100 um straight ahead (+z). Stepping 10 um sideways turns the force by
    # atan(10 / 100) = 0.0997 rad; the fit finds d0 = [0, 0, 100] from the directions alone
    # (the tensions are any), starting 20 % short and off to the side.
    d0 = np.array([0.0, 0.0, 100.0])
    dx = np.array([[0, 0, 0], [10, 0, 0], [0, 10, 0], [-10, 5, 0], [0, -10, 2]], float)
    v = d0 - dx
    F = np.array([30.0, 50.0, 40.0, 60.0, 20.0])[:, None] * v / np.linalg.norm(v, axis=1)[:, None]
    assert math.atan2(-F[1, 0], F[1, 2]) == pytest.approx(math.atan(0.1)) == pytest.approx(0.09967, abs=1e-5)
    d, cov, r = fit_wire_vector(dx, F, [5.0, -3.0, 80.0])
    assert d == pytest.approx(d0, abs=1e-7)
    assert np.abs(r).max() < 1e-9 and np.abs(cov).max() < 1e-12


def test_hinge_fit_worked_by_hand():
    s = np.array([0.0, 0.5, 1.0, 1.5, 2.0, 2.5, 3.0])
    bias, slope, knee = np.array([20.0, -20.0, 20.0]), np.array([30.0, 20.0, 10.0]), 1.2
    F = bias + np.maximum(knee - s, 0.0)[:, None] * slope       # at s = 0: [56, 4, 32] mN
    assert F[0] == pytest.approx([56.0, 4.0, 32.0])
    fit = fit_hinge(s, F)
    assert fit["knee"] == pytest.approx(knee, abs=1e-6)
    assert fit["bias"] == pytest.approx(bias, abs=1e-6) and fit["slope"] == pytest.approx(slope, abs=1e-5)
    assert fit["taut"].tolist() == [True, True, True, False, False, False, False]


# --------------------------------------------------------------------------- the simulated bench

def _errors(cal, scenario):
    return (cal.stiffness / scenario.wire.stiffness - 1, cal.natural_length / scenario.wire.natural_length - 1,
            float(np.linalg.norm(cal.bias_mN - np.asarray(scenario.sensor.bias_mN))))


@pytest.mark.parametrize("role", ["follower", "leader"])
def test_recovers_the_wire_on_the_paper_bench(role):
    s = load_scenario("paper")
    cal, arm = calibrate_scenario(s, role, seed=0, plan=QUICK)
    k_err, l_err, b_err = _errors(cal, s)
    assert abs(k_err) < 0.01 and abs(l_err) < 0.005 and b_err < 1.0
    # the uncertainties are the fits' and say what the error is
    assert abs(k_err) * s.wire.stiffness < 5 * cal.stiffness_std
    assert abs(l_err) * s.wire.natural_length < 5 * cal.natural_length_std
    assert arm.true_peak_mN <= s.max_force_mN and cal.peak_force_mN <= s.max_force_mN
    # back where it started: the leader's start is on the stage's grid; the follower's is not
    # (the wire law puts it there), and the stage can come back to within half a step an axis
    assert np.abs(cal.end_um - cal.start_um).max() <= (0 if role == "leader" else s.stage.resolution_um / 2) + 1e-9
    assert cal.counts()["across"] > 0 and cal.counts()["along"] > 0 and cal.counts()["tare"] > 0


def test_the_tare_removes_a_bias_and_a_wrong_belief_changes_nothing_measured():
    s = load_scenario("paper").with_overrides(**{"sensor.bias_mN": [20.0, -20.0, 20.0], "belief.stiffness": 90.0,
                                                 "belief.natural_length": 2400.0})
    cal, arm = calibrate_scenario(s, "follower", seed=1, plan=QUICK)
    k_err, l_err, b_err = _errors(cal, s)
    assert b_err < 1.0 and abs(k_err) < 0.01 and abs(l_err) < 0.005
    assert arm.true_peak_mN <= s.max_force_mN


def test_every_move_goes_through_the_guard_and_stays_below_max_force(monkeypatch):
    import comanip.calibrate as calibrate_module
    from comanip.episode import make_guard
    s = load_scenario("paper").with_overrides(max_force_mN=150.0)
    passed, executed = [], []

    def spy_guard(role, scenario):
        guard = make_guard(role, scenario)
        real = guard.filter

        def filter(*a, **kw):
            out = real(*a, **kw)
            passed.append(out.copy())
            return out
        guard.filter = filter
        return guard

    arm = SimulatedArm(s, "follower", 2)
    real_move = arm.move_by
    arm.move_by = lambda d: (executed.append(np.array(d, float)), real_move(d))
    monkeypatch.setattr("comanip.episode.make_guard", spy_guard)
    cal, _ = calibrate_module.calibrate_scenario(s, "follower", plan=QUICK, arm=arm)
    moved = [p for p in passed if np.any(p != 0)]
    assert len(executed) == len(moved) == cal.moves > 50
    assert all(np.array_equal(a, b) for a, b in zip(executed, moved))
    assert arm.true_peak_mN <= s.max_force_mN and cal.peak_force_mN < 0.6 * s.max_force_mN


def test_a_slack_wire_and_a_sensor_read_the_wrong_way_round_are_one_line(capsys):
    slack = ["calibrate", "--set", "follower.initial_slack_um=5", "--set", "follower.frame_offset_um=[0, 0, 0]"]
    assert main(slack) == 1
    assert "tension it first" in one_line_error(capsys, "comanip calibrate: ")
    assert main(slack + ["--set", "sensor.bias_mN=[20, 20, 20]"]) == 1
    assert "slack at the start" in one_line_error(capsys, "comanip calibrate: ")
    s = load_scenario("paper")
    arm = SimulatedArm(s, "follower", 0)
    start = arm.read_position()
    real = arm.read_force
    arm.read_force = lambda: -real()            # a sensor that reads the gripper's pull on the wire
    with pytest.raises(CalibrationError, match="sensor's axes or sign"):
        calibrate_scenario(s, "follower", arm=arm)
    assert np.abs(arm.read_position() - start).max() <= s.stage.resolution_um / 2 + 1e-9
    assert arm.true_peak_mN <= s.max_force_mN


# --------------------------------------------------------------------------- the command

def test_json_keys_and_the_fragment_loads_back(tmp_path, capsys):
    assert main(["calibrate", "--json", "--repeats", "1", "--out", str(tmp_path), "--seed", "4",
                 "--set", "sensor.bias_mN=[5, 0, -5]"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert set(JSON_KEYS) <= set(out)
    for key in ("stiffness", "natural_length"):
        assert isinstance(out[key], float) and out[f"{key}_std"] > 0
    assert len(out["bias_mN"]) == len(out["bias_std_mN"]) == 3
    assert out["seed"] == 4 and out["peak_force_mN"] <= out["max_force_mN"]
    fragment = tmp_path / "calibration-follower.toml"
    assert out["fragment"] == str(fragment) and (tmp_path / "calibration-follower.png").stat().st_size > 10_000
    # run, agent, demo and bench take it with --set-file (demo hands it on as --set @FILE)
    from comanip.commands import run as run_command
    from comanip.commands._common import scenario_from_args
    p = argparse.ArgumentParser()
    run_command.add_arguments(p)
    for argv in (["--set-file", str(fragment)], ["--set", f"@{fragment}"],
                 ["--set", "wire.stiffness=1", "--set-file", str(fragment)]):
        s = scenario_from_args(p.parse_args(argv))
        assert s.wire.stiffness == pytest.approx(out["stiffness"], rel=1e-6)
        assert s.wire.natural_length == pytest.approx(out["natural_length"], rel=1e-6)
        assert s.sensor.bias_mN == pytest.approx(out["bias_mN"], abs=1e-4)
        assert s.leader.goal_um == load_scenario("paper").leader.goal_um
    s = scenario_from_args(p.parse_args(["--set-file", str(fragment), "--set", "wire.stiffness=50"]))
    assert s.wire.stiffness == 50                                   # in order: the later one wins


def test_the_printed_report(capsys):
    assert main(["calibrate", "--role", "leader", "--repeats", "1"]) == 0
    text = capsys.readouterr().out
    for phrase in ("stiffness", "+-", "natural length", "sensor bias", "residual rms", "back at the start",
                   "the bench's truth"):
        assert phrase in text


@pytest.mark.parametrize("argv, message", [
    (["--readings", "-1"], "--readings: expected an integer in [0, 100000]"),
    (["--precision", "0"], "--precision: expected a number in (0, 0.5]"),
    (["--force-fraction", "1.5"], "--force-fraction: expected a number in (0, 0.9]"),
    (["--turn", "nan"], "--turn: expected a number in (0, 0.5] rad, got nan"),
    (["--sensor", "localhost"], "--sensor localhost: expected HOST:PORT"),
    (["--sensor", "localhost:99999", "--stage", "localhost:1"], "--sensor: expected an integer in [1, 65535]"),
    (["--stage", "localhost:1"], "--sensor and --stage go together"),
    (["--ports-file", "/nonexistent/ports.json"], "--ports-file /nonexistent/ports.json"),
    (["--set-file", "/nonexistent/frag.toml"], "/nonexistent/frag.toml: no such file"),
    (["--set", "wire.stiffness=-1"], "wire.stiffness: must be > 0"),
    (["--role", "leader", "--sensor", "localhost:1", "--stage", "localhost:2", "--sensor-timeout", "0"],
     "--sensor-timeout"),
])
def test_bad_input_is_one_line_and_nothing_moves(monkeypatch, capsys, argv, message):
    monkeypatch.setattr("comanip.calibrate.calibrate", lambda *a, **k: pytest.fail("the calibration ran"))
    assert main(["calibrate", *argv]) == 2
    assert message in one_line_error(capsys)


def test_bad_fragments_are_one_line(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr("comanip.calibrate.calibrate", lambda *a, **k: pytest.fail("the calibration ran"))
    cases = {"unknown.toml": ("[wire]\nstifness = 3\n", "wire.stifness: no such scenario entry"),
             "table.toml": ("[wire.stiffness]\nx = 1\n", "wire.stiffness: a table where the scenario has a value"),
             "empty.toml": ("", "no entries"),
             "bad.toml": ("[wire\n", "not valid TOML")}
    for name, (text, message) in cases.items():
        (tmp_path / name).write_text(text)
        for command in ("calibrate", "run"):
            assert main([command, "--set-file", str(tmp_path / name)]) == 2
            assert message in one_line_error(capsys)
    (tmp_path / "file").write_text("x")
    assert main(["calibrate", "--out", str(tmp_path / "file")]) == 2
    assert "is a file, not a folder" in one_line_error(capsys)


# --------------------------------------------------------------------------- an arm's own sensor and stage

def test_through_the_arms_own_sensor_and_stage_over_loopback(capsys, tmp_path):
    from comanip.commands import calibrate as command
    from comanip.hardware.benchd import Bench
    s = load_scenario("paper")
    with Bench(s, seed=5) as bench:
        start = bench.stages["follower"].get_position()
        ports = tmp_path / "ports.json"
        ports.write_text(json.dumps(bench.addresses))
        a = bench.addresses["follower"]
        p = argparse.ArgumentParser()
        command.add_arguments(p)
        given = p.parse_args(["--sensor", f"{a['sensor'][0]}:{a['sensor'][1]}", "--stage", f"127.0.0.1:{a['stage'][1]}"])
        assert command._endpoints(given) == command._endpoints(p.parse_args(["--ports-file", str(ports)])) \
            == ((a["sensor"][0], a["sensor"][1]), bench.stage_url("follower"))
        assert main(["calibrate", "--ports-file", str(ports), "--repeats", "1", "--json"]) == 0
        out = json.loads(capsys.readouterr().out)
        assert abs(out["stiffness"] / s.wire.stiffness - 1) < 0.01
        assert abs(out["natural_length"] / s.wire.natural_length - 1) < 0.005
        assert np.linalg.norm(out["bias_mN"]) < 1.0 and out["bench"] == "sensor and stage"
        assert np.abs(bench.stages["follower"].get_position() - start).max() <= s.stage.resolution_um / 2 + 1e-9
        assert bench.stages["follower"].move_count == out["moves"] > 50
        assert bench.stages["leader"].move_count == 0            # the other arm stays still
        assert bench.peak_force_mN <= s.max_force_mN
    # a sensor that sends nothing: one line, exit 3, and the stage is not moved
    with Bench(s, seed=5) as bench:
        a = bench.addresses["follower"]
        bench.netft["follower"].close()
        assert main(["calibrate", "--sensor", f"{a['sensor'][0]}:{a['sensor'][1]}", "--stage",
                     bench.stage_url("follower"), "--startup-timeout", "0.3"]) == 3
        assert "sensor_timeout" in one_line_error(capsys, "comanip calibrate follower: ")
        assert bench.stages["follower"].move_count == 0


class _Reading:
    def __init__(self, force):
        self.force_mN, self.ok = np.asarray(force, float), True


class _Sensor:
    """A sensor stub: always the same force (mN); ``read(0)`` has nothing queued."""

    def __init__(self, force):
        self.force, self.reads = force, 0

    def read(self, timeout_s=None):
        from comanip.hardware.netft import SensorTimeout
        if timeout_s == 0:
            raise SensorTimeout("nothing queued")
        self.reads += 1
        return _Reading(self.force)


class _Stage:
    """A stage without move_to_and_wait: records each move_to target (um)."""

    def __init__(self):
        self.position, self.targets, self.waits = np.zeros(3), [], 0

    def get_position(self):
        return self.position.copy()

    def move_to(self, target):
        self.targets.append(np.asarray(target, float).copy())
        self.position = np.asarray(target, float).copy()

    def wait_move(self, timeout_s):
        self.waits += 1


def test_a_controller_that_runs_its_axes_one_by_one_is_sent_the_shortening_axes_first():
    from comanip.calibrate import SensorStageArm
    stage = _Stage()
    # The wire pulls along +x and +y (towards the other arm), a little along -z. The step
    # [1, -2, 3] um: +x shortens the wire (F_x d_x = 10), -z lengthens it a little (-3), -y most (-10).
    arm = SensorStageArm(_Sensor([10.0, 5.0, -1.0]), stage, axis_by_axis=True)
    arm.read_force()
    arm.move_by([1.0, -2.0, 3.0])
    assert [t.tolist() for t in stage.targets] == [[1, 0, 0], [1, 0, 3], [1, -2, 3]]
    assert stage.waits == 3 and arm.read_position().tolist() == [1, -2, 3]
    vector = _Stage()                                # a controller that moves all axes together
    arm = SensorStageArm(_Sensor([10.0, 5.0, -1.0]), vector)
    arm.read_force()
    arm.move_by([1.0, -2.0, 3.0])
    assert [t.tolist() for t in vector.targets] == [[1, -2, 3]]
