"""A bench run read back from its logs, and drawn."""

import json
import sys

import numpy as np
import pytest

from comanip.hardware.runlog import load_arm_log, load_run


def _write(path, rows, torn=False):
    text = "".join(json.dumps(r) + "\n" for r in rows)
    path.write_text(text + ('{"event": "step", "k": ' if torn else ""))


def _agent_rows(role, t0, n, rate=100.0):
    rows = [{"role": role, "t": 0.0, "event": "start", "t_wall": t0, "scenario": "paper", "rate_hz": rate}]
    for k in range(n):
        rows.append({"role": role, "event": "step", "k": k, "t_wall": t0 + k / rate, "force": [10.0 + k, 0.0, 0.0],
                     "seq": k + 1, "status": 0, "position": [0.5 * k, 0.0, 0.0], "step": [0.5, 0.0, 0.0],
                     "planned": [1.0, 0.0, 0.0], "done": k == n - 1, "guard": "", "mode": "transport",
                     "work_ms": 2.0, "late": k == 2})
    return rows


def test_a_crashed_agent_log_reads_up_to_its_last_whole_line(tmp_path):
    _write(tmp_path / "leader.jsonl", _agent_rows("leader", 1000.0, 5), torn=True)
    log = load_arm_log(tmp_path / "leader.jsonl")
    assert log.role == "leader" and log.cycles == 5 and log.end is None
    np.testing.assert_allclose(log.force_mN[:, 0], [10, 11, 12, 13, 14])
    assert log.late.tolist() == [False, False, True, False, False]
    assert np.linalg.norm(log.step_um, axis=1).tolist() == [0.5] * 5


def test_a_run_puts_both_arms_and_the_bench_on_one_time_axis(tmp_path):
    _write(tmp_path / "leader.jsonl", _agent_rows("leader", 1000.0, 4) + [{"role": "leader", "event": "end"}])
    _write(tmp_path / "follower.jsonl", _agent_rows("follower", 1000.002, 4))
    _write(tmp_path / "bench.jsonl", [{"t": 0.5, "event": "start", "wall": 999.5, "scenario": "paper"},
                                      {"t": 0.6, "event": "state", "force_norm": 80.0, "peak_mN": 90.0},
                                      {"t": 1.0, "event": "state", "force_norm": 81.0, "peak_mN": 81.0}])
    run = load_run(tmp_path)
    assert run.t0_wall == 1000.0 and run.scenario == "paper"
    np.testing.assert_allclose(run.t(run.follower.t_wall)[:2], [0.002, 0.012])
    np.testing.assert_allclose(run.t(run.bench_t_wall), [-0.4, 0.0])
    assert run.bench_peak_mN.tolist() == [90.0, 81.0]
    assert run.leader.end == {"role": "leader", "event": "end"}


def test_a_folder_without_agent_logs_is_a_clear_error(tmp_path):
    with pytest.raises(ValueError, match="no agent log"):
        load_run(tmp_path)
    (tmp_path / "leader.jsonl").write_text('{"event": "state"}\n')
    with pytest.raises(ValueError, match="not an agent log"):
        load_run(tmp_path)


def test_plot_command_draws_one_arm_alone(tmp_path, capsys):
    from comanip.cli import main
    _write(tmp_path / "f.jsonl", _agent_rows("follower", 5.0, 30))
    assert main(["plot", "--follower-log", str(tmp_path / "f.jsonl"), "--out", str(tmp_path / "f.png")]) == 0
    assert (tmp_path / "f.png").read_bytes()[:4] == b"\x89PNG"
    capsys.readouterr()
    assert main(["plot", str(tmp_path / "nothing")]) == 2
    assert capsys.readouterr().err.strip() == \
        f"comanip plot: no agent log (leader.jsonl or follower.jsonl) in {tmp_path / 'nothing'}"
