"""Runs recorded as MCAP, the log format of ROS 2 that Foxglove and PlotJuggler open.

One file holds one run: each arm's pose and wrench as ROS 2 messages
(``geometry_msgs/msg/PoseStamped``, ``geometry_msgs/msg/WrenchStamped``, CDR-encoded by
``mcap-ros2-support``; no ROS install is needed to write or read them), the planners'
diagnostics and the guards' decisions on JSON channels with a JSON Schema each, and the
scenario (as TOML text), the method and the planner parameters as MCAP metadata.

Units: ROS messages are in SI units, as ROS tools expect (REP 103): positions in metres
(``um / 1e6``), forces in newtons (``mN / 1e3``); each channel's metadata says so. The JSON
channels carry the log's own numbers in the log's own units (um, mN, rad), under the log's
own column names, written so that they read back bit for bit (Python's shortest repr of a
float; NaN as ``null``, infinities as the strings ``"inf"`` and ``"-inf"``). A ROS value
times 1e6 (or 1e3) is the logged number to within one unit in its last place, so it prints
as the CSV and JSONL logs print it, to their last digit.

Time: a simulated episode's step ``k`` is logged at ``k / rate_hz`` s from 0 (the planning
rate: the scenario's ``sensor.planning_rate_hz``, else 100 Hz); an agent's cycle at its
wall clock (``time.time()``, as its JSONL log's ``t_wall``).

Chunks: :class:`McapRecorder` closes a chunk and hands it to the operating system every
``flush_steps`` steps, so a file whose writer was killed (``kill -9``, a power cut aside)
holds every step up to its last whole chunk; :func:`read_mcap` reads such a file up to
there (``Recording.complete`` is False).

The extra 'mcap' (``pip install -e '.[mcap]'`` in a checkout): packages ``mcap`` and
``mcap-ros2-support``.
"""

from __future__ import annotations

import dataclasses
import io
import json
import math
import struct
from pathlib import Path
from typing import Any, Iterable

import numpy as np

__all__ = ["McapRecorder", "AgentRecorder", "Recording", "write_episode", "read_mcap", "require",
           "scenario_toml", "merge_steps", "EPISODE_CHANNELS", "AGENT_CHANNELS", "FLUSH_STEPS", "UM_PER_M", "MN_PER_N"]

#: Steps (cycles) per chunk: what a killed writer can lose at most (0.1 s at 100 Hz).
FLUSH_STEPS = 10
#: Unit conversions into the ROS messages (SI): metres are um / UM_PER_M, newtons mN / MN_PER_N
#: (a division, so that ``m * UM_PER_M`` gives the um back exactly for 97 % of values and
#: within one unit in the last place for the rest; multiplying by 1e-6 instead: 71 %).
UM_PER_M = 1e6
MN_PER_N = 1e3
#: The planning rate (Hz) of a simulated episode's time axis when its scenario names none.
DEFAULT_RATE_HZ = 100.0

POSE = "geometry_msgs/msg/PoseStamped"
WRENCH = "geometry_msgs/msg/WrenchStamped"
_SEP = "=" * 80
_HEADER = f"""{_SEP}
MSG: std_msgs/Header
builtin_interfaces/Time stamp
string frame_id
{_SEP}
MSG: builtin_interfaces/Time
int32 sec
uint32 nanosec
"""
#: The ROS 2 message definitions (``ros2msg``, dependencies concatenated as rosbag2 writes them).
MSGDEFS = {
    POSE: f"""std_msgs/Header header
geometry_msgs/Pose pose
{_HEADER}{_SEP}
MSG: geometry_msgs/Pose
Point position
Quaternion orientation
{_SEP}
MSG: geometry_msgs/Point
float64 x
float64 y
float64 z
{_SEP}
MSG: geometry_msgs/Quaternion
float64 x 0
float64 y 0
float64 z 0
float64 w 1
""",
    WRENCH: f"""std_msgs/Header header
geometry_msgs/Wrench wrench
{_HEADER}{_SEP}
MSG: geometry_msgs/Wrench
Vector3 force
Vector3 torque
{_SEP}
MSG: geometry_msgs/Vector3
float64 x
float64 y
float64 z
""",
}

_HINT = "install the extra 'mcap' (pip install -e '.[mcap]' in a checkout)"


def require() -> None:
    """ImportError (one line naming the extra) unless ``mcap`` and ``mcap-ros2-support`` import."""
    try:
        import mcap.writer  # noqa: F401
        import mcap_ros2.decoder  # noqa: F401
        from mcap_ros2._dynamic import serialize_dynamic  # noqa: F401
    except ImportError as e:
        raise ImportError(f"MCAP recording needs the packages mcap and mcap-ros2-support ({e.name or e}): "
                          f"{_HINT}") from None


# --------------------------------------------------------------------------- JSON values

def _json_number(x) -> float | str | None:
    x = float(x)
    if math.isfinite(x):
        return x
    if math.isnan(x):
        return None
    return "inf" if x > 0 else "-inf"


def _json_value(v):
    """A log value as JSON: numbers exact (repr), NaN null, infinities "inf"/"-inf"."""
    if isinstance(v, float):                      # numpy's float64 too
        return float(v) if math.isfinite(v) else _json_number(v)
    if v is None or isinstance(v, str):
        return v
    if isinstance(v, (list, tuple)):
        return [_json_value(x) for x in v]
    if isinstance(v, dict):
        return {str(k): _json_value(x) for k, x in v.items()}
    if isinstance(v, (bool, np.bool_)):
        return bool(v)
    if isinstance(v, (int, np.integer)):
        return int(v)
    if isinstance(v, np.floating):
        return _json_number(v)
    if isinstance(v, np.ndarray):
        return [_json_value(x) for x in v.tolist()]
    return str(v)


def _restore(v, schema: dict | None):
    """The inverse of :func:`_json_value`, led by the value's JSON Schema: null and
    "inf"/"-inf" where a number may stand are NaN and infinities again."""
    if not schema:
        return v
    kind = schema.get("type")
    if kind == "array" and isinstance(v, list):
        return [_restore(x, schema.get("items")) for x in v]
    if kind == "object" and isinstance(v, dict):
        props = schema.get("properties", {})
        return {k: _restore(x, props.get(k)) for k, x in v.items()}
    if "number" in (kind if isinstance(kind, list) else [kind]):
        if v is None:
            return math.nan
        if v == "inf":
            return math.inf
        if v == "-inf":
            return -math.inf
    return v


_NUMBER = {"type": ["number", "null", "string"]}
_KINDS = {
    "number": _NUMBER,
    "vector": {"type": "array", "items": _NUMBER, "minItems": 3, "maxItems": 3},
    "integer": {"type": "integer"},
    "string": {"type": "string"},
    "boolean": {"type": "boolean"},
}


def _schema(title: str, fields: dict[str, tuple[str | dict, str]]) -> dict:
    """A JSON Schema of an object with ``fields`` (name -> (kind, description)); a kind is a
    name of :data:`_KINDS` or a JSON Schema of its own (a nested object)."""
    props = {}
    for name, (kind, doc) in fields.items():
        base = kind if isinstance(kind, dict) else _KINDS[kind]
        props[name] = {**base, "description": doc + (
            " (null: NaN; \"inf\"/\"-inf\": infinite)" if kind in ("number", "vector") else "")}
    return {"title": title, "type": "object", "properties": props}


# --------------------------------------------------------------------------- channels

_STEP = {"step": ("integer", "step index k of the episode")}
#: A simulated episode's JSON channels: topic -> {log column: (kind, description)}. Every
#: column of :attr:`EpisodeResult.log` is on exactly one of them, under its own name and units.
EPISODE_CHANNELS: dict[str, dict[str, tuple[str, str]]] = {
    "/bench/state": {
        **_STEP,
        "x_a": ("vector", "um, the leader's gripper, bench frame (truth)"),
        "x_b": ("vector", "um, the follower's gripper, bench frame (truth)"),
        "force_b": ("vector", "mN, the wire's true pull on the follower"),
        "force_b_meas": ("vector", "mN, the follower's sensor reading"),
        "force_a_meas": ("vector", "mN, the leader's sensor reading"),
        "force_norm": ("number", "mN, |force_b|"),
        "slack": ("number", "1 if the true wire is slack, else 0"),
    },
    "/leader/planner": {
        **_STEP,
        "step_a": ("vector", "um, the leader's executed increment"),
        "xi_a": ("number", "xi_a of eq. 3 (after its clip)"),
        "leader_mode": ("string", "the leader's mode (initial, transport, approach, hold, done)"),
        "leader_done": ("number", "1 once the leader is done (eq. 24), else 0"),
    },
    "/follower/planner": {
        **_STEP,
        "step_b": ("vector", "um, the follower's executed increment"),
        "compensation": ("vector", "um, eqs. 6-11"),
        "direction_compensation": ("vector", "um, the direction part of the compensation"),
        "magnitude_compensation": ("vector", "um, the magnitude part of the compensation"),
        "following": ("vector", "um, the following motion of eq. 12"),
        "estimate": ("vector", "um, the estimate of the leader's step (eq. 14)"),
        "reconstructed": ("vector", "um, the reconstructed leader step (eq. 13)"),
        "confidence": ("number", "the confidence C of eqs. 15-21, in [0, 1]"),
        "xi_c": ("number", "xi_c of the confidence's update"),
        "case": ("number", "the case of eq. 20 (0: prediction within epsilon; -1: none)"),
        "theta": ("number", "rad, the angle to the desired force"),
        "angle_step": ("number", "rad, the compensation's turn this step"),
        "prediction_error": ("number", "mN, the predicted against the read force (eq. 19)"),
        "stiffness_estimate": ("number", "mN/um, the stiffness the follower plans with (the robust "
                                         "follower's learned one; NaN for an external follower)"),
        "follower_mode": ("string", "the follower's mode (initial, track, slack, resume, done)"),
        "follower_done": ("number", "1 once the follower is done, else 0"),
    },
    "/guard": {
        **_STEP,
        "guard_hold": ("number", "1 if a guard held its arm this step, else 0"),
        "guard_scaled": ("number", "1 if a guard shortened a step, else 0"),
        "guard_reason": ("string", "the guards' reasons, 'leader:<reason>,follower:<reason>' ('' for none)"),
    },
}

#: An agent's JSON channels (``/<role>/...``): the fields of its JSONL ``step`` line, split by
#: what they tell; together they are the whole line (``role`` is the topic's prefix).
AGENT_CHANNELS: dict[str, dict[str, tuple[str, str]]] = {
    "cycle": {
        "k": ("integer", "cycle index"),
        "t": ("number", "s since the agent's start (its scheduler clock)"),
        "t_wall": ("number", "s, time.time() when the cycle was logged"),
        "force": ("vector", "mN, the reading planned from, the stage's axes"),
        "seq": ("integer", "the Net F/T record's rdt_sequence"),
        "status": ("integer", "the Net F/T record's status word"),
        "position": ("vector", "um, the stage's read-back, its own frame"),
        "work_ms": ("number", "ms, the cycle's work"),
        "late": ("boolean", "the cycle overran its period"),
    },
    "guard": {
        "k": ("integer", "cycle index"),
        "planned": ("vector", "um, the planner's increment, before the guard"),
        "step": ("vector", "um, the executed increment (what the guard let through)"),
        "guard": ("string", "the guard's reason for holding or cutting ('' for none)"),
    },
    "planner": {
        "k": ("integer", "cycle index"),
        "mode": ("string", "the planner's mode"),
        "done": ("boolean", "the planner is done"),
    },
}
#: What ``/<role>/planner`` carries besides its log fields: the planner's diagnostics.
DIAGNOSTICS = "diagnostics"
_EVENTS = {"event": ("string", "start or end"), "t_wall": ("number", "s, time.time()")}


def scenario_toml(scenario) -> str:
    """The scenario as a TOML file that :func:`comanip.scenarios.load_scenario` reads back."""

    def value(v) -> str:
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, str):
            return json.dumps(v)          # JSON's escapes are a subset of TOML's basic strings
        if isinstance(v, float) and not math.isfinite(v):
            return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf")
        if isinstance(v, (list, tuple)):
            return "[" + ", ".join(value(x) for x in v) + "]"
        return repr(v)

    data = scenario.to_dict()
    lines = [f"{k} = {value(v)}" for k, v in data.items() if not isinstance(v, dict)]
    for k, v in data.items():
        if isinstance(v, dict):
            lines += ["", f"[{k}]"] + [f"{kk} = {value(vv)}" for kk, vv in v.items()]
    return "\n".join(lines) + "\n"


def _params_toml(params) -> str:
    from comanip.planners.params import load_params, params_to_toml
    return params_to_toml(load_params(params))


# --------------------------------------------------------------------------- the writer

class McapRecorder:
    """An MCAP file written as a run goes: ROS 2 poses and wrenches, JSON messages, metadata.

    ``output`` is a path (opened, truncated) or a binary stream. A chunk is closed and flushed
    to the operating system every ``flush_steps`` calls of :meth:`end_step` (None: only when
    it reaches ``chunk_size`` bytes and at :meth:`close`), so that a writer killed mid-run
    leaves every step before its last chunk readable. :meth:`close` writes the summary (the
    index) and closes a file it opened.
    """

    def __init__(self, output, *, flush_steps: int | None = FLUSH_STEPS, chunk_size: int = 1 << 20):
        require()
        from mcap.well_known import SchemaEncoding
        from mcap.writer import CompressionType, Writer
        from mcap_ros2._dynamic import serialize_dynamic
        self._serialize_dynamic, self._ros2 = serialize_dynamic, SchemaEncoding.ROS2
        self._own = not hasattr(output, "write")
        self._stream = open(output, "wb") if self._own else output
        self._writer = Writer(self._stream, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        # No "ros2" profile: that one describes rosbag2's files, whose channels are all CDR; this
        # file has JSON channels too.
        self._writer.start(profile="", library="comanip")
        self._stream.flush()
        self._channels: dict[str, int] = {}
        self._encoders: dict[str, Any] = {}
        self._schemas: dict[str, int] = {}
        self.flush_steps = flush_steps
        self.steps = 0
        self.topics = self._channels         # topic -> channel id, as registered
        self.closed = False

    # channels
    def _ros_channel(self, topic: str, datatype: str, metadata: dict[str, str]) -> int:
        cid = self._channels.get(topic)
        if cid is None:
            if datatype not in self._schemas:
                self._schemas[datatype] = self._writer.register_schema(datatype, self._ros2,
                                                                       MSGDEFS[datatype].encode())
                self._encoders[datatype] = self._serialize_dynamic(datatype, MSGDEFS[datatype])[datatype]
            cid = self._writer.register_channel(topic, "cdr", self._schemas[datatype], metadata)
            self._channels[topic] = cid
        return cid

    def json_channel(self, topic: str, schema: dict, metadata: dict[str, str] | None = None) -> int:
        """Register the JSON channel ``topic`` with its JSON Schema (once; later calls return its id)."""
        cid = self._channels.get(topic)
        if cid is None:
            sid = self._writer.register_schema(schema.get("title", topic), "jsonschema", json.dumps(schema).encode())
            cid = self._writer.register_channel(topic, "json", sid, metadata or {})
            self._channels[topic] = cid
        return cid

    # messages
    @staticmethod
    def _header(t_ns: int, frame_id: str) -> dict:
        return {"stamp": {"sec": t_ns // 1_000_000_000, "nanosec": t_ns % 1_000_000_000}, "frame_id": frame_id}

    def _add(self, cid: int, t_ns: int, data: bytes, sequence: int) -> None:
        self._writer.add_message(channel_id=cid, log_time=t_ns, publish_time=t_ns, data=data,
                                 sequence=sequence & 0xFFFFFFFF)

    def pose(self, topic: str, t_ns: int, position_um, frame_id: str, sequence: int = 0) -> None:
        """A ``PoseStamped`` at ``position_um`` (um, 3; written in metres), no rotation."""
        cid = self._ros_channel(topic, POSE, {"units": "position in m (um / 1e6)", "frame_id": frame_id})
        x, y, z = (float(v) / UM_PER_M for v in position_um)
        msg = {"header": self._header(t_ns, frame_id),
               "pose": {"position": {"x": x, "y": y, "z": z},
                        "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}}
        self._add(cid, t_ns, self._encoders[POSE](msg), sequence)

    def wrench(self, topic: str, t_ns: int, force_mN, frame_id: str, sequence: int = 0) -> None:
        """A ``WrenchStamped`` of ``force_mN`` (mN, 3; written in newtons), zero torque (the
        planners use the force only)."""
        cid = self._ros_channel(topic, WRENCH, {"units": "force in N (mN / 1e3), torque not measured (0)",
                                                "frame_id": frame_id})
        x, y, z = (float(v) / MN_PER_N for v in force_mN)
        msg = {"header": self._header(t_ns, frame_id),
               "wrench": {"force": {"x": x, "y": y, "z": z}, "torque": {"x": 0.0, "y": 0.0, "z": 0.0}}}
        self._add(cid, t_ns, self._encoders[WRENCH](msg), sequence)

    def json(self, topic: str, t_ns: int, message: dict, sequence: int = 0) -> None:
        """One JSON message on ``topic`` (registered by :meth:`json_channel`)."""
        try:                 # a message of plain finite numbers, strings and lists: as it is
            text = json.dumps(message, allow_nan=False)
        except (ValueError, TypeError):      # NaN, infinities, numpy values
            text = json.dumps({k: _json_value(v) for k, v in message.items()}, allow_nan=False)
        data = text.encode()
        self._add(self._channels[topic], t_ns, data, sequence)

    def metadata(self, name: str, data: dict[str, str]) -> None:
        """An MCAP metadata record (written and flushed at once)."""
        self._writer.add_metadata(name, {str(k): str(v) for k, v in data.items()})
        self._stream.flush()

    def end_step(self) -> None:
        """One step's messages are in: close the chunk every ``flush_steps`` steps."""
        self.steps += 1
        if self.flush_steps and self.steps % self.flush_steps == 0:
            self._writer.flush()

    def close(self) -> None:
        """Write the summary and the footer; close the file if this recorder opened it."""
        if self.closed:
            return
        self.closed = True
        self._writer.finish()
        self._stream.flush()
        if self._own:
            self._stream.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def _run_metadata(scenario, method: str, params, **more) -> dict[str, dict[str, str]]:
    return {"scenario": {"name": scenario.name, "toml": scenario_toml(scenario)},
            "run": {"method": method, "params_toml": _params_toml(params),
                    "units": "ROS messages in SI (m, N); JSON channels in the log's units (um, mN, rad, s)",
                    **{k: str(v) for k, v in more.items()}}}


def write_episode(result, output, rate_hz: float | None = None, flush_steps: int | None = None) -> None:
    """Write an :class:`~comanip.episode.EpisodeResult` to ``output`` (a path or a binary
    stream) as MCAP: per step ``k`` at ``k / rate_hz`` s, ``/leader/pose`` and
    ``/follower/pose`` (``x_a``, ``x_b``: bench truth, frame ``bench``), ``/leader/wrench`` and
    ``/follower/wrench`` (each sensor's reading), ``/bench/wrench`` (the wire's true pull on
    the follower) and the JSON channels of :data:`EPISODE_CHANNELS`; the scenario, method,
    seed and parameters as metadata at the start, the metrics at the end.

    ``rate_hz``: the planning rate of the time axis (default: the scenario's
    ``sensor.planning_rate_hz``, else 100 Hz). ``flush_steps``: close a chunk every so many
    steps (default: one chunk a MiB; a whole file is written at once anyway)."""
    scenario = result.scenario
    if rate_hz is None:
        rate_hz = scenario.sensor.planning_rate_hz or DEFAULT_RATE_HZ
    rate_hz = float(rate_hz)
    if not (math.isfinite(rate_hz) and rate_hz > 0):
        raise ValueError(f"rate_hz: expected a positive number of Hz, got {rate_hz!r}")
    log, n = result.log, result.n_steps
    with McapRecorder(output, flush_steps=flush_steps) as rec:
        for name, data in _run_metadata(scenario, result.method, result.params, seed=result.seed,
                                        source="simulation", rate_hz=rate_hz,
                                        time="step k at k / rate_hz s").items():
            rec.metadata(name, data)
        channels = {topic: dict(fields) for topic, fields in EPISODE_CHANNELS.items()}
        listed = {c for fields in channels.values() for c in fields}
        other = [c for c in log if c not in listed]          # a column added to the log later
        if other:
            channels["/episode/other"] = {**_STEP, **{c: ("vector" if log[c].ndim == 2 else
                                                           "number" if log[c].dtype.kind == "f" else "string",
                                                           "log column") for c in other}}
        for topic, fields in channels.items():
            rec.json_channel(topic, _schema(topic, fields), {"units": "the log's (um, mN, rad)"})
        cols = {topic: [c for c in fields if c != "step"] for topic, fields in channels.items()}
        for k in range(n):
            t_ns = round(k * 1e9 / rate_hz)
            rec.pose("/leader/pose", t_ns, log["x_a"][k], "bench", k)
            rec.pose("/follower/pose", t_ns, log["x_b"][k], "bench", k)
            rec.wrench("/leader/wrench", t_ns, log["force_a_meas"][k], "bench", k)
            rec.wrench("/follower/wrench", t_ns, log["force_b_meas"][k], "bench", k)
            rec.wrench("/bench/wrench", t_ns, log["force_b"][k], "bench", k)
            for topic, names in cols.items():
                rec.json(topic, t_ns, {"step": k, **{c: log[c][k] for c in names}}, k)
            rec.end_step()
        rec.metadata("metrics", {k: json.dumps(_json_value(v)) for k, v in result.metrics.items()})


class AgentRecorder:
    """One agent's run as MCAP, written as it goes (see :mod:`comanip.hardware.agent`).

    :meth:`line` takes each line of the agent's JSONL log (the same dict, before it is
    written): a ``start`` line opens the run (its fields as metadata ``start``), each ``step``
    line becomes ``/<role>/pose`` and ``/<role>/wrench`` (the stage's own frame,
    ``<role>_stage``) and the JSON channels of :data:`AGENT_CHANNELS`; the planner's
    diagnostics (optional: its ``diagnostics`` dataclass, every field) go on
    ``/<role>/planner`` as the object ``diagnostics``. An ``end`` line is written as metadata
    ``end`` before the summary. Times are the lines' ``t_wall``.
    """

    def __init__(self, path, role: str, scenario, method: str, params, rate_hz: float,
                 flush_steps: int = FLUSH_STEPS):
        self.role = role
        self.frame_id = f"{role}_stage"
        self.rec = McapRecorder(path, flush_steps=flush_steps)
        for name, data in _run_metadata(scenario, method, params, role=role, source="bench", rate_hz=rate_hz,
                                        time="the agent's wall clock, time.time()").items():
            self.rec.metadata(name, data)
        self._units = {"units": "the agent log's (um, mN, s, ms)"}
        for name, fields in AGENT_CHANNELS.items():
            if name != "planner":          # at the first step, with the diagnostics' fields
                self.rec.json_channel(f"/{role}/{name}", _schema(f"{role} {name}", fields), self._units)
        self.rec.json_channel(f"/{role}/events", _schema(f"{role} events", _EVENTS), self._units)

    def _planner_channel(self, diagnostics: dict | None) -> None:
        fields = dict(AGENT_CHANNELS["planner"])
        if diagnostics is not None:
            fields[DIAGNOSTICS] = (_schema("diagnostics", {n: (_kind_of(v), "") for n, v in diagnostics.items()}),
                                   "the planner's diagnostics after this cycle's step (um, mN, rad)")
        self.rec.json_channel(f"/{self.role}/planner", _schema(f"{self.role} planner", fields), self._units)

    def line(self, line: dict, diagnostics=None) -> None:
        """Record one log line (the dict the JSONL log writes) and the planner's diagnostics."""
        event = line.get("event")
        t_ns = round(float(line.get("t_wall", 0.0)) * 1e9)
        if event == "step":
            k, r = int(line["k"]), self.role
            self.rec.pose(f"/{r}/pose", t_ns, line["position"], self.frame_id, k)
            self.rec.wrench(f"/{r}/wrench", t_ns, line["force"], self.frame_id, k)
            diag = None
            if diagnostics is not None:
                diag = {f.name: _plain(getattr(diagnostics, f.name)) for f in dataclasses.fields(diagnostics)}
            if f"/{r}/planner" not in self.rec.topics:
                self._planner_channel(diag)
            for name, fields in AGENT_CHANNELS.items():
                msg = {f: line.get(f) for f in fields}
                if name == "planner" and diag is not None:
                    msg[DIAGNOSTICS] = diag
                self.rec.json(f"/{r}/{name}", t_ns, msg, k)
            self.rec.end_step()
        elif event in ("start", "end"):
            self.rec.json(f"/{self.role}/events", t_ns, {"event": event, "t_wall": line.get("t_wall")})
            self.rec.metadata(event, {k: json.dumps(_json_value(v)) for k, v in line.items()})

    def close(self) -> None:
        self.rec.close()


def _plain(v):
    """A diagnostics value as plain Python (an array a list, a numpy scalar a Python one)."""
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, np.generic):
        return v.item()
    return v


def _kind_of(v) -> str:
    if isinstance(v, (bool, np.bool_)):
        return "boolean"
    if isinstance(v, (int, np.integer)):
        return "integer"
    if isinstance(v, (float, np.floating)):
        return "number"
    if isinstance(v, (np.ndarray, list, tuple)):
        return "vector"
    return "string"


# --------------------------------------------------------------------------- reading

@dataclasses.dataclass
class Recording:
    """An MCAP file read back: ``messages[topic]`` is a list of ``(log_time_ns, message)`` in
    file order (ROS messages decoded by ``mcap-ros2-support`` as attribute objects, JSON ones
    as dicts with NaN and infinities restored); ``metadata[name]`` a dict of strings;
    ``channels[topic]`` the channel's metadata. ``complete`` is False for a file cut short (its
    writer killed): it was read up to its last whole record; ``chunks`` counts the chunks read."""

    messages: dict[str, list[tuple[int, Any]]]
    metadata: dict[str, dict[str, str]]
    channels: dict[str, dict[str, str]]
    complete: bool
    chunks: int

    def topic(self, name: str) -> list:
        """The messages of ``name`` (without their times)."""
        return [m for _, m in self.messages.get(name, [])]


def read_mcap(path) -> Recording:
    """Read an MCAP file written by :class:`McapRecorder` (or any MCAP file of ROS 2 and JSON
    channels) record by record, so that a file without its summary (a killed writer) is read
    up to its last whole chunk. ValueError (one line) when the file is not MCAP at all."""
    require()
    from mcap.exceptions import EndOfFile, InvalidMagic, McapError
    from mcap.records import Channel, Chunk, Footer, Message, Metadata, Schema
    from mcap.stream_reader import StreamReader, breakup_chunk
    from mcap_ros2.decoder import DecoderFactory

    from mcap.writer import MCAP0_MAGIC
    try:
        data = Path(path).read_bytes()
    except OSError as e:
        raise ValueError(f"{path}: cannot be read ({e.strerror or e})") from None
    if data[:len(MCAP0_MAGIC)] != MCAP0_MAGIC:
        raise ValueError(f"{path}: not an MCAP file (it does not start with MCAP's magic bytes)")
    ros = DecoderFactory()
    schemas: dict[int, Schema] = {}
    chans: dict[int, Channel] = {}
    json_schemas: dict[int, dict] = {}
    out = Recording(messages={}, metadata={}, channels={}, complete=False, chunks=0)

    def take(record) -> None:
        if isinstance(record, Schema):
            schemas[record.id] = record
        elif isinstance(record, Channel):
            chans[record.id] = record
            out.channels[record.topic] = dict(record.metadata)
            out.messages.setdefault(record.topic, [])
            schema = schemas.get(record.schema_id)
            if record.message_encoding == "json" and schema is not None and schema.encoding == "jsonschema":
                json_schemas[record.id] = json.loads(schema.data)
        elif isinstance(record, Message):
            ch = chans[record.channel_id]
            if ch.message_encoding == "json":
                msg = _restore(json.loads(record.data), json_schemas.get(ch.id))
            else:
                decode = ros.decoder_for(ch.message_encoding, schemas.get(ch.schema_id))
                msg = decode(record.data) if decode is not None else record.data
            out.messages[ch.topic].append((record.log_time, msg))
        elif isinstance(record, Metadata):
            out.metadata[record.name] = dict(record.metadata)

    try:
        for record in StreamReader(io.BytesIO(data), emit_chunks=True).records:
            if isinstance(record, Chunk):
                inner = breakup_chunk(record, validate_crc=True)   # a chunk is whole, or not read
                out.chunks += 1
                for r in inner:
                    take(r)
            else:
                take(record)
            if isinstance(record, Footer):
                # whole only with the closing magic too: a file cut inside those last 8 bytes
                # has its footer but is not whole
                out.complete = data.endswith(MCAP0_MAGIC)
    except (InvalidMagic, EndOfFile, McapError, ValueError, KeyError, struct.error):
        pass      # the file ends inside a record (its writer was killed): read up to there
    return out


def merge_steps(recording: Recording, topics: Iterable[str], key: str = "step") -> dict[int, dict]:
    """The JSON messages of ``topics`` merged by their ``key`` (``"step"`` for an episode's,
    ``"k"`` for an agent's): one dict a step."""
    rows: dict[int, dict] = {}
    for topic in topics:
        for m in recording.topic(topic):
            rows.setdefault(m[key], {}).update(m)
    return rows
