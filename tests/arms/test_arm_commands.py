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
