"""MCAP recording of a simulated episode: read back with the mcap reader and the ROS 2 decoder,
compared with the episode's CSV log value by value; a file cut short reads up to its last chunk."""

import csv
import math
import sys
import tomllib

import numpy as np
import pytest

pytest.importorskip("mcap")
pytest.importorskip("mcap_ros2")

from mcap.reader import make_reader  # noqa: E402
from mcap_ros2.decoder import DecoderFactory  # noqa: E402

from comanip.cli import main  # noqa: E402
from comanip.episode import _fmt, run_episode  # noqa: E402
from comanip.planners.params import load_params  # noqa: E402
from comanip.recording import (EPISODE_CHANNELS, McapRecorder, merge_steps, read_mcap, require,  # noqa: E402
                               scenario_toml, write_episode)
from comanip.scenarios import scenario_from_dict  # noqa: E402

#: The ROS topics of an episode: topic -> (log column, the message's vector, its scale to the log's unit).
ROS = {"/leader/pose": ("x_a", "pose.position", 1e6), "/follower/pose": ("x_b", "pose.position", 1e6),
       "/leader/wrench": ("force_a_meas", "wrench.force", 1e3),
       "/follower/wrench": ("force_b_meas", "wrench.force", 1e3), "/bench/wrench": ("force_b", "wrench.force", 1e3)}


def _csv(path):
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    return rows[0], rows[1:]


def _vector(msg, dotted):
    for part in dotted.split("."):
        msg = getattr(msg, part)
    return [msg.x, msg.y, msg.z]


@pytest.fixture(scope="module", params=[("paper", True), ("fault-dropout", True)], ids=["paper", "fault-dropout"])
def episode(request, tmp_path_factory):
    """An episode, its CSV log and its MCAP file (the dropout scenario logs NaN readings)."""
    name, guard = request.param
    r = run_episode(name, guard=guard)
    d = tmp_path_factory.mktemp(name)
    return r, r.to_csv(d / "log.csv"), r.to_mcap(d / "run.mcap")


def test_every_ros_message_decodes_with_the_mcap_reader_and_matches_the_csv(episode):
    result, csv_path, mcap_path = episode
    header, rows = _csv(csv_path)
    col = {name: i for i, name in enumerate(header)}
    seen = {topic: 0 for topic in ROS}
    rate_hz = result.scenario.sensor.planning_rate_hz or 100.0       # the scenario's planning rate
    with open(mcap_path, "rb") as fh:           # the package's own reader, with its index
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        assert reader.get_summary().statistics.message_count == (len(ROS) + len(EPISODE_CHANNELS)) * result.n_steps
        for schema, channel, message, ros in reader.iter_decoded_messages(topics=list(ROS)):
            column, field, scale = ROS[channel.topic]
            k = seen[channel.topic]
            seen[channel.topic] += 1
            assert message.log_time == round(k * 1e9 / rate_hz) == ros.header.stamp.sec * 10**9 + ros.header.stamp.nanosec
            assert ros.header.frame_id == "bench"
            for i, (axis, value) in enumerate(zip("xyz", _vector(ros, field))):
                assert _fmt(value * scale) == rows[k][col[f"{column}_{axis}"]]      # to the CSV's last digit
                logged = result.log[column][k, i]                                   # and to a unit in the last place
                assert abs(value * scale - logged) <= np.spacing(abs(logged)) or (math.isnan(value) and math.isnan(logged))
            if channel.topic.endswith("pose"):
                o = ros.pose.orientation
                assert (o.x, o.y, o.z, o.w) == (0.0, 0.0, 0.0, 1.0)
    assert seen == {topic: result.n_steps for topic in ROS}


def test_the_json_channels_hold_every_column_of_the_log_bit_for_bit(episode):
    result, csv_path, mcap_path = episode
    rec = read_mcap(mcap_path)
    assert rec.complete
    steps = merge_steps(rec, EPISODE_CHANNELS)
    assert sorted(steps) == list(range(result.n_steps))
    header, rows = _csv(csv_path)
    assert {c for fields in EPISODE_CHANNELS.values() for c in fields} - {"step"} == set(result.log)
    assert "/episode/other" not in rec.messages          # every column is on a named channel
    for name, arr in result.log.items():
        got = [steps[k][name] for k in range(result.n_steps)]
        if arr.dtype == object:
            assert got == list(arr)
        else:
            assert np.array_equal(np.asarray(got, float), arr, equal_nan=True)
    cells = {name: i for i, name in enumerate(header)}
    for k, row in enumerate(rows):
        for name, i in cells.items():
            base, _, axis = name.rpartition("_")
            if name == "step":
                value = steps[k]["step"]
            elif name not in result.log and axis in "xyz" and base in result.log:
                value = steps[k][base]["xyz".index(axis)]
            else:
                value = steps[k][name]
            assert _fmt(value) == row[i], (k, name)
    if result.scenario.name == "fault-dropout":       # the NaN readings came back as NaN
        assert np.isnan(result.log["force_b_meas"]).any()


def test_the_scenario_method_and_parameters_are_metadata_that_read_back(episode):
    result, _, mcap_path = episode
    rec = read_mcap(mcap_path)
    meta = rec.metadata
    assert scenario_from_dict(tomllib.loads(meta["scenario"]["toml"])) == result.scenario
    assert meta["scenario"]["name"] == result.scenario.name
    assert meta["run"]["method"] == result.method and int(meta["run"]["seed"]) == result.seed
    params = tmp = None
    tmp = mcap_path.with_suffix(".params.toml")
    tmp.write_text(meta["run"]["params_toml"])
    params = load_params(tmp)
    assert params == result.params
    assert float(meta["run"]["rate_hz"]) == (result.scenario.sensor.planning_rate_hz or 100.0)
    assert "m" in rec.channels["/leader/pose"]["units"] and "N" in rec.channels["/leader/wrench"]["units"]
    assert float(meta["metrics"]["peak_force_mN"]) == result.metrics["peak_force_mN"]


def test_a_scenario_with_overrides_is_written_as_toml_that_loads_back():
    s = run_episode("paper", max_steps=1).scenario.with_overrides(**{"description": 'a "quoted" one\n',
                                                                     "sensor.bias_mN": [1.5, -2.0, 0.0]})
    assert scenario_from_dict(tomllib.loads(scenario_toml(s))) == s


def test_the_time_axis_follows_the_planning_rate(tmp_path):
    r = run_episode("paper", max_steps=5)
    write_episode(r, tmp_path / "r.mcap", rate_hz=250.0)
    rec = read_mcap(tmp_path / "r.mcap")
    assert [t for t, _ in rec.messages["/guard"]] == [0, 4_000_000, 8_000_000, 12_000_000, 16_000_000]
    with pytest.raises(ValueError, match="rate_hz"):
        write_episode(r, tmp_path / "bad.mcap", rate_hz=0.0)


def test_a_file_cut_anywhere_reads_up_to_its_last_chunk(tmp_path):
    """A writer killed mid-run: every step of each whole chunk is there, each exact, nothing after."""
    r = run_episode("paper", guard=True, max_steps=60)
    path = tmp_path / "whole.mcap"
    write_episode(r, path, flush_steps=10)
    data = path.read_bytes()
    whole = read_mcap(path)
    assert whole.complete and whole.chunks == 6
    seen = set()
    for cut in range(8, len(data), max(len(data) // 97, 1)):
        part = tmp_path / "cut.mcap"
        part.write_bytes(data[:cut])
        rec = read_mcap(part)
        assert not rec.complete
        counts = {len(v) for t, v in rec.messages.items()}
        assert len(counts) <= 1                    # every channel holds the same steps
        n = counts.pop() if counts else 0
        assert n == 10 * rec.chunks                # whole chunks of 10 steps, nothing partial
        for topic, msgs in rec.messages.items():
            assert msgs == whole.messages[topic][:n] if topic not in ROS else \
                [_vector(m, ROS[topic][1]) for _, m in msgs] == [_vector(m, ROS[topic][1])
                                                                 for _, m in whole.messages[topic][:n]]
        if rec.chunks:
            assert rec.metadata["scenario"] == whole.metadata["scenario"]     # written before the first chunk
        seen.add(rec.chunks)
    assert seen == {0, 1, 2, 3, 4, 5, 6}


def test_the_recorder_flushes_each_chunk_to_the_file_as_it_closes(tmp_path):
    """What a kill leaves: the bytes on disk while the writer is still open."""
    path = tmp_path / "live.mcap"
    rec = McapRecorder(path, flush_steps=3)
    rec.json_channel("/x", {"type": "object", "properties": {"k": {"type": "integer"}}})
    for k in range(7):
        rec.json("/x", k, {"k": k})
        rec.pose("/p", k, [k, 2.0 * k, 0.5], "bench")
        rec.end_step()
    live = read_mcap(path)           # open, not closed: two chunks of three steps are on disk
    assert not live.complete and live.chunks == 2
    assert live.topic("/x") == [{"k": k} for k in range(6)]
    assert [m.pose.position.x * 1e6 for m in live.topic("/p")] == pytest.approx(list(range(6)))
    rec.close()
    done = read_mcap(path)
    assert done.complete and len(done.topic("/x")) == 7


def test_not_an_mcap_file_is_one_line(tmp_path):
    bad = tmp_path / "x.mcap"
    bad.write_text("step,x_a_x\n0,1\n")
    with pytest.raises(ValueError, match="not an MCAP file") as e:
        read_mcap(bad)
    assert "\n" not in str(e.value)


def test_cli_run_writes_the_mcap_beside_the_csv(tmp_path, capsys):
    assert main(["run", "--out", str(tmp_path), "--mcap", str(tmp_path / "run.mcap")]) == 0
    assert f"wrote {tmp_path / 'run.mcap'}" in capsys.readouterr().out
    rec = read_mcap(tmp_path / "run.mcap")
    header, rows = _csv(tmp_path / "paper-proposed.csv")
    assert rec.complete and len(rec.topic("/follower/pose")) == len(rows)
    assert [_fmt(m.pose.position.x * 1e6) for m in rec.topic("/follower/pose")] == \
        [row[header.index("x_b_x")] for row in rows]


def test_cli_run_refuses_an_mcap_path_it_cannot_write_before_it_runs(tmp_path, capsys):
    assert main(["run", "--mcap", str(tmp_path / "no" / "run.mcap")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("comanip: --mcap") and "no such directory" in err and "\n" not in err
    assert main(["run", "--mcap", str(tmp_path)]) == 2
    assert "is a directory" in capsys.readouterr().err


def test_without_the_packages_the_hint_names_the_extra(tmp_path, monkeypatch, capsys):
    for name in [m for m in sys.modules if m == "mcap" or m.startswith(("mcap.", "mcap_ros2"))]:
        monkeypatch.setitem(sys.modules, name, None)
    monkeypatch.setitem(sys.modules, "mcap_ros2", None)
    with pytest.raises(ImportError, match=r"pip install -e '\.\[mcap\]'"):
        require()
    assert main(["run", "--mcap", str(tmp_path / "run.mcap")]) == 2
    err = capsys.readouterr().err.strip()
    assert "pip install -e '.[mcap]'" in err and "\n" not in err
    assert not (tmp_path / "run.mcap").exists()
