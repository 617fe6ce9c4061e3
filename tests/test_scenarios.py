"""Scenario files: every shipped one loads; bad entries get one line naming the key."""

import pytest

from comanip.config import ConfigError
from comanip.scenarios import load_scenario, scenario_names

PAPER = """
name = "t"
[wire]
stiffness = {k}
natural_length = 3200.0
[leader]
goal_um = [400.0, 500.0, 100.0]
[follower]
desired_force_mN = {fd}
initial_force_mN = [55.1, 42.8, 37.4]
{extra}
"""


def write(tmp_path, k="69.3", fd="[70.0, 50.0, 30.0]", extra=""):
    path = tmp_path / "s.toml"
    path.write_text(PAPER.format(k=k, fd=fd, extra=extra))
    return path


@pytest.mark.parametrize("name", scenario_names())
def test_shipped_scenarios_load(name):
    assert load_scenario(name).name == name


def test_paper_numbers():
    s = load_scenario("paper")
    assert s.wire.stiffness == 69.3 and s.wire.natural_length == 3200
    assert s.leader.goal_um == (400, 500, 100) and s.follower.desired_force_mN == (70, 50, 30)
    assert s.follower.initial_force_mN == (55.1, 42.8, 37.4) and s.leader.max_step_um == 5


@pytest.mark.parametrize("kwargs, message", [
    ({"k": "-69.3"}, "wire.stiffness: must be > 0"),
    ({"k": "nan"}, "wire.stiffness: must be finite"),
    ({"fd": "[700.0, 0.0, 0.0]"}, "desired_force_mN: magnitude 700.0 mN is not below max_force_mN"),
    ({"fd": "[70.0, 50.0]"}, "follower.desired_force_mN: expected 3 numbers"),
    ({"extra": "[sensor]\nnoise = 1.0"}, "sensor: unknown key 'noise'"),
    ({"extra": "colour = 'red'"}, "unknown key 'colour'"),
])
def test_bad_entries(tmp_path, kwargs, message):
    with pytest.raises(ConfigError) as exc:
        load_scenario(write(tmp_path, **kwargs))
    assert message in str(exc.value) and "\n" not in str(exc.value)


def test_unknown_scenario_and_bad_toml(tmp_path):
    with pytest.raises(ConfigError, match="unknown scenario 'nope'"):
        load_scenario("nope")
    bad = tmp_path / "b.toml"
    bad.write_text("x = [")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_scenario(bad)


def test_overrides_are_validated():
    s = load_scenario("paper").with_overrides(**{"sensor.noise_mN": 0.5})
    assert s.sensor.noise_mN == 0.5
    with pytest.raises(ConfigError, match="must be >= 0"):
        load_scenario("paper").with_overrides(**{"sensor.noise_mN": -1})
    with pytest.raises(ConfigError, match="unknown key"):
        load_scenario("paper").with_overrides(**{"sensor.nois_mN": 1})


@pytest.mark.parametrize("name, content, message", [
    ("binary.toml", b"\x00\x9f\x92\x96\xff", "not a text file (not UTF-8 at byte 1)"),
    ("latin1.toml", "name = 'caf\xe9'\n".encode("latin-1"), "not a text file"),
    ("deep.toml", ("x = " + "[" * 5000 + "]" * 5000).encode(), "nested too deeply to read"),
    ("deep-table.toml", ("x = " + "{a = " * 3000 + "1" + "}" * 3000).encode(), "nested too deeply to read"),
    ("folder.toml", None, "is a folder, not a TOML file"),
])
def test_unreadable_files_are_one_line(tmp_path, name, content, message):
    path = tmp_path / name
    if content is None:
        path.mkdir()
    else:
        path.write_bytes(content)
    with pytest.raises(ConfigError) as exc:
        load_scenario(path)
    assert message in str(exc.value) and "\n" not in str(exc.value)


def test_an_empty_file_names_what_is_missing(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text("")
    with pytest.raises(ConfigError) as exc:
        load_scenario(path)
    assert "wire" in str(exc.value) and "\n" not in str(exc.value)


@pytest.mark.parametrize("data", [[1, 2, 3], {"name": "t", "wire": {"stiffness": [[[[1]]]] * 1000}}])
def test_odd_mappings_are_one_line(data):
    from comanip.scenarios import scenario_from_dict
    with pytest.raises(ConfigError) as exc:
        scenario_from_dict(data, where="t")
    assert "\n" not in str(exc.value) and len(str(exc.value)) < 400


def test_a_leader_start_or_goal_beyond_the_stage_travel_is_one_line():
    paper = load_scenario("paper")
    with pytest.raises(ConfigError, match=r"paper.leader.goal_um: \[30000.0, 0.0, 0.0\] um is beyond the stage's travel"):
        paper.with_overrides(**{"leader.goal_um": [30000.0, 0.0, 0.0]})
    with pytest.raises(ConfigError, match="leader.start_um"):
        paper.with_overrides(**{"leader.start_um": [0.0, -25000.5, 0.0]})
