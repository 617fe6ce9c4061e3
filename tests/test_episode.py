"""The episode loop, the bench and the command line."""

import json

import numpy as np
import pytest

from comanip.bench import SimStage, Wire
from comanip.cli import main
from comanip.episode import run_episode
from comanip.planners.params import load_params, params_to_toml


def test_same_scenario_same_numbers():
    a = run_episode("paper", "proposed", max_steps=60)
    b = run_episode("paper", "proposed", max_steps=60)
    c = run_episode("paper", "proposed", max_steps=60, seed=5)
    assert np.array_equal(a.log["force_b_meas"], b.log["force_b_meas"])
    assert not np.array_equal(a.log["force_b_meas"], c.log["force_b_meas"])


def test_initial_force_is_the_scenarios():
    r = run_episode("paper", "proposed", max_steps=1)
    assert np.allclose(r.log["force_b"][0], [55.1, 42.8, 37.4])


def test_stage_resolution_limits_and_frame():
    st = SimStage([1.0, 2.0, 3.0], resolution_um=0.5, travel_um=10, origin_um=[1, 2, 3])
    assert np.allclose(st.read_position(), 0)
    assert np.allclose(st.move_by([0.3, -0.2, 0.0]), [0.5, 0.0, 0.0])
    st.move_by([100, 0, 0])
    assert st.read_position()[0] == 10
    with pytest.raises(ValueError, match="stiffness"):
        Wire(-1, 3200)


def test_params_file_round_trip(tmp_path):
    p = load_params()
    path = tmp_path / "p.toml"
    path.write_text(params_to_toml(p, header="test"))
    assert load_params(path) == p


def test_cli_paper_writes_everything(tmp_path, capsys):
    assert main(["paper", "--out", str(tmp_path)]) == 0
    for name in ("fig7.png", "fig8.png", "fig9.png", "proposed.csv", "comparative.csv", "metrics.json"):
        assert (tmp_path / name).stat().st_size > 0
    summary = json.loads((tmp_path / "metrics.json").read_text())
    assert summary["ratios_comparative_over_proposed"]["peak_force"] > 1
    assert "peak force (mN)" in capsys.readouterr().out


def test_cli_bad_override_is_one_line(capsys):
    assert main(["run", "--set", "wire.stiffness=-1"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("comanip:") and "stiffness" in err and "\n" not in err


def test_paper_is_another_name_for_the_proposed_method():
    a = run_episode("paper", "paper", max_steps=40)
    b = run_episode("paper", "proposed", max_steps=40)
    assert a.method == b.method == "proposed"
    np.testing.assert_array_equal(a.log["step_b"], b.log["step_b"])
    with pytest.raises(ValueError, match="unknown method 'papers'"):
        run_episode("paper", "papers", max_steps=5)


def test_the_log_becomes_a_dataframe_one_row_a_step():
    pd = pytest.importorskip("pandas")          # the 'data' extra
    r = run_episode("paper", max_steps=12)
    df = r.to_pandas()
    assert isinstance(df, pd.DataFrame) and len(df) == r.n_steps == 12
    np.testing.assert_array_equal(df["force_norm"].to_numpy(), r.log["force_norm"])


@pytest.mark.parametrize("kw", [{"seed": -1}, {"seed": 2.5}, {"max_steps": 0}, {"max_steps": 10**9}, {"max_steps": 1.5}])
def test_a_bad_seed_or_step_budget_is_one_line(kw):
    from comanip.config import ConfigError
    with pytest.raises(ConfigError, match="seed|max_steps"):
        run_episode("paper", **kw)


def test_a_save_that_fails_midway_leaves_the_old_log_whole(tmp_path, monkeypatch):
    import comanip.episode as episode
    r = run_episode("paper")
    paths = r.save(tmp_path)
    before = paths["log"].read_bytes()

    def broken(v):
        raise OSError("disk full")
    monkeypatch.setattr(episode, "_fmt", broken)
    with pytest.raises(OSError):
        r.to_csv(paths["log"])
    assert paths["log"].read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["paper-proposed.csv", "paper-proposed.json"]


def _drive_external(scenario, guard, action, max_steps=80):
    from comanip.episode import episode_loop
    loop = episode_loop(scenario, "proposed", None, 0, max_steps, 0, None, guard, True)
    observation = next(loop)
    try:
        while True:
            observation = loop.send(action(observation))
    except StopIteration as end:
        return end.value


def test_an_unguarded_external_follower_is_handed_a_missing_reading_not_refused():
    # The policy sees the dropout's NaN reading and answers; nothing plans from it here.
    seen = []
    result = _drive_external("fault-dropout", False, lambda o: seen.append(o["force_mN"]) or np.zeros(3))
    assert result.n_steps == 80 and any(np.isnan(f).all() for f in seen)


def test_an_external_increment_that_is_not_three_numbers_is_held_by_the_guard_or_refused():
    for bad in ([1.0, 2.0], "abc", 1.0):
        result = _drive_external("paper", True, lambda o, bad=bad: bad, max_steps=20)
        assert "follower:bad_step" in result.log["guard_reason"][0]
        with pytest.raises(ValueError, match="3 numbers in um"):
            _drive_external("paper", False, lambda o, bad=bad: bad, max_steps=20)
