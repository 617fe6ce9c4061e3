"""Bad options of bench, agent, demo and sensor: one line on stderr naming the flag, exit 2,
before anything is started, connected or moved."""

import pytest

from comanip.cli import main

AGENT = ["agent", "leader", "--sensor-port", "1", "--stage-port", "1"]
NOWHERE = "/proc/comanip-no-such-folder"       # a folder that cannot be made, not even by root

BAD = [            # (argv, the flag the error names); TMP is a folder of the test's own
    (["bench", "--rate", "nan"], "--rate"),
    (["bench", "--rate", "0"], "--rate"),
    (["bench", "--sensor-rate", "-1"], "--sensor-rate"),
    (["bench", "--duration", "nan"], "--duration"),
    (["bench", "--duration", "1e308"], "--duration"),
    (["bench", "--host", "8.8.8.8"], "--host"),
    (["bench", "--ports-file", "TMP"], "--ports-file"),
    (["bench", "--ports-file", f"{NOWHERE}/ports.json"], "--ports-file"),
    (["bench", "--log", "TMP"], "--log"),
    (["bench", "--log", f"{NOWHERE}/bench.jsonl"], "--log"),
    ([*AGENT, "--rate", "0"], "--rate"),
    ([*AGENT, "--rate", "inf"], "--rate"),
    ([*AGENT, "--move-phase", "2"], "--move-phase"),
    ([*AGENT, "--catch-up", "nan"], "--catch-up"),
    ([*AGENT, "--sensor-rotation", "nan", "0", "0"], "--sensor-rotation"),
    ([*AGENT, "--startup-timeout", "nan"], "--startup-timeout"),
    ([*AGENT, "--sensor-timeout", "nan"], "--sensor-timeout"),
    ([*AGENT, "--move-timeout", "0"], "--move-timeout"),
    ([*AGENT, "--start-at", "nan"], "--start-at"),
    ([*AGENT, "--start-at", "inf"], "--start-at"),
    ([*AGENT, "--max-steps", "-5"], "--max-steps"),
    ([*AGENT, "--done-cycles", "0"], "--done-cycles"),
    ([*AGENT, "--held-cycles", "-1"], "--held-cycles"),
    ([*AGENT, "--held-cycles", str(10 ** 30)], "--held-cycles"),
    ([*AGENT, "--max-steps", str(10 ** 30)], "--max-steps"),
    ([*AGENT, "--host", "::1"], "--host"),                      # an IPv6 literal: refused with no DNS
    (["sensor", "--port", "9", "--host", "::1"], "--host"),
    ([*AGENT, "--counts-per-force", "nan"], "--counts-per-force"),
    ([*AGENT, "--baud", "0"], "--baud"),
    (["agent", "leader", "--sensor-port", "70000", "--stage-port", "1"], "--sensor-port"),
    ([*AGENT, "--timing-file", "TMP"], "--timing-file"),
    ([*AGENT, "--log", f"{NOWHERE}/leader.jsonl"], "--log"),
    (["agent", "leader", "--ports-file", "TMP/missing.json"], "--ports-file"),
    (["agent", "leader", "--ports-file", "TMP/missing.json", "--ports-wait", "0.05"], "--ports-file"),
    (["agent", "leader", "--ports-file", "TMP/missing.json", "--ports-wait", "nan"], "--ports-wait"),
    ([*AGENT, "--ports-wait", "5"], "--ports-wait"),
    (["demo", "--rate", "0"], "--rate"),
    (["demo", "--bench-rate", "nan"], "--bench-rate"),
    (["demo", "--sensor-rate", "-1"], "--sensor-rate"),
    (["demo", "--max-steps", "-5"], "--max-steps"),
    (["demo", "--move-phase", "2"], "--move-phase"),
    (["demo", "--catch-up", "nan"], "--catch-up"),
    (["demo", "--timeout", "inf"], "--timeout"),
    (["demo", "--sensor-timeout", "nan"], "--sensor-timeout"),
    (["demo", "--kill", "follower", "--kill-after", "nan"], "--kill-after"),
    (["sensor", "--port", "9", "--seconds", "inf"], "--seconds"),
    (["sensor", "--port", "9", "--rate", "nan"], "--rate"),
    (["sensor", "--port", "9", "--sensor-timeout", "nan"], "--sensor-timeout"),
    (["sensor", "--port", "9", "--sensor-rotation", "0", "inf", "0"], "--sensor-rotation"),
    (["sensor", "--port", "0"], "--port"),
    ([*AGENT, "--force-unit", "bogus"], "--force-unit"),
    (["calibrate", "--stage-timeout", "nan"], "--stage-timeout"),    # checked on the simulated bench too
    (["calibrate", "--force-unit", "bogus"], "--force-unit"),
    (["calibrate", "--move-timeout", "-1"], "--move-timeout"),
]


@pytest.mark.parametrize("argv, flag", BAD, ids=[" ".join(a[:1] + a[-2:]) for a, _ in BAD])
def test_a_bad_option_is_one_line_naming_it_and_exit_2(argv, flag, tmp_path, capsys):
    argv = [a.replace("TMP", str(tmp_path)) for a in argv]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"comanip: {flag}"), err


def test_the_agent_takes_a_start_time_within_the_hour(capsys):
    import time

    from comanip.hardware.agent import check_start
    assert check_start("--start-at", str(time.time() + 5)) > time.time()
    with pytest.raises(ValueError, match="--start-at: expected a wall-clock time"):
        check_start("--start-at", time.time() + 7200)
