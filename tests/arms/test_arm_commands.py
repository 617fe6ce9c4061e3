"""The commands on arm scenarios: ``comanip run`` names why an arm stopped; ``comanip agent``
drives a scenario's arm through a simulated joint controller (``--stage-protocol arm-sim``)."""

from __future__ import annotations

from comanip.cli import main


def test_run_names_why_the_arm_stopped(capsys):
    code = main(["run", "--scenario", "cable-ur5e-reach", "--method", "robust", "--guard"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 1 and len(err) == 1
    assert err[0].startswith("comanip: the episode did not succeed: ")
    assert "follower arm stopped: singularity (manipulability" in err[0]


def test_run_names_no_arm_when_none_stopped(capsys):
    code = main(["run", "--scenario", "cable-ur5e", "--method", "robust", "--guard", "--set", "max_steps=5"])
    err = capsys.readouterr().err
    assert code == 1 and "arm stopped" not in err and "did not succeed" in err


def _agent_args(*argv):
    import argparse

    from comanip.hardware import agent
    p = argparse.ArgumentParser()
    agent.add_arguments(p)
    args = p.parse_args(list(argv))
    agent.check_arguments(args)
    return args


def test_agent_builds_the_scenarios_arm_and_moves_it():
    import numpy as np

    from comanip.commands._common import scenario_from_args
    from comanip.engine import initial_positions
    from comanip.hardware.agent import make_stage
    from comanip.hardware.arm_stage import ArmStage
    from comanip.hardware.stage import Stage
    args = _agent_args("follower", "--scenario", "paper-arms", "--stage-protocol", "arm-sim", "--sensor-port", "1")
    scenario = scenario_from_args(args)
    with make_stage(args, "arm-sim", scenario) as stage:
        assert isinstance(stage, ArmStage) and isinstance(stage, Stage)
        assert stage.spec == scenario.follower.arm
        start = stage.get_position()          # the follower's own frame: the bench's less frame_offset_um
        expected = initial_positions(scenario)[1] - np.asarray(scenario.follower.frame_offset_um)
        np.testing.assert_allclose(start, expected, atol=0.05)          # encoders 1e-6 rad: about 0.02 um
        stage.move_to(start + [3.0, -2.0, 1.0])
        np.testing.assert_allclose(stage.get_position() - start, [3.0, -2.0, 1.0], atol=0.1)
        assert stage.move_count == 1 and stage.last_fraction == 1.0
    again = make_stage(args, "arm-sim", scenario).get_position()       # seeded: the same encoder readings
    np.testing.assert_array_equal(again, start)


def test_agent_arm_sim_without_an_arm_table_is_one_line(capsys):
    code = main(["agent", "leader", "--scenario", "paper-arms", "--stage-protocol", "arm-sim", "--sensor-port", "1"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1
    assert "--stage-protocol arm-sim" in err[0] and "[leader.arm]" in err[0]


def test_agent_arm_sim_refuses_a_stage_url(capsys):
    code = main(["agent", "follower", "--scenario", "paper-arms", "--stage-protocol", "arm-sim", "--sensor-port", "1",
                 "--stage-url", "/dev/ttyUSB0"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "--stage-url" in err[0]
