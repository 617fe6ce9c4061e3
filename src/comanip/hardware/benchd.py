"""``comanip bench``: a simulated bench served over the same protocols as the real one.

One process holds the wire physics and serves, per arm, a Net F/T-compatible sensor
endpoint (:class:`~comanip.hardware.netft.NetFTServer`, UDP RDT) and a stage endpoint
(:class:`~comanip.hardware.stage.StageServer` in front of a
:class:`~comanip.hardware.stage.SimulatedStage`, TCP line protocol), each on its own
port. An arm's program (``comanip agent``) talks only to its own two endpoints. With
``stage_protocol="ds102"`` (``--stage-protocol ds102``) each stage is served as a Suruga
Seiki DS102 controller instead (:class:`~comanip.hardware.ds102_sim.DS102Server`).

Physics. The leader's stage frame is the bench frame; the follower's stage reads zero
at its own origin, ``follower.frame_offset_um`` in the bench frame. The true force on
the follower is ``Wire.force_on_follower(x_a, x_b)``, the leader's sensor reads minus
that. Each sensor record is computed when the box samples it (``--sensor-rate``, 1000 Hz
by default) from the stages' positions at that instant, so a record sampled after a
stage move has completed reflects it; noise, rounding, bias, drift, spikes, dropouts and
saturation come from the scenario's ``[sensor]`` table through
:class:`~comanip.bench.sensor.ForceSensor`. The bench is set up by the in-process
episode's builders (:func:`comanip.engine.initial_positions`,
:func:`~comanip.engine.bench_generators`, :func:`~comanip.engine.sensor_records`): the
same start and, for a seed, the same sensor streams. The stages round to
``stage.resolution_um`` as the episode's do (:func:`comanip.bench.stage.round_to_resolution`)
and, as a controller does, refuse moves beyond ``stage.travel_um``.
The scenario's ``[faults]`` (step-indexed) are not applied here.

Every stage move updates the true force at once and the bench keeps the peak of ``|F|``
over every state the stages were ever in (no state between two log rows is missed).

Log. JSON Lines, appended and flushed line by line (readable after a crash): a
``{"event": "start", ...}`` line with the addresses, then one ``{"event": "state", ...}``
row per physics tick (``--rate``, 200 Hz by default: ``t`` (s since start), ``x_a``,
``x_b`` (um, bench frame), ``force_b`` (mN), ``force_norm``, ``peak_mN`` (peak of |F|
since the previous row), ``moves_a``/``moves_b``, ``stops_a``/``stops_b``), and on a
clean stop a ``{"event": "stop", ...}`` line with the final state and the overall peak.
"""

from __future__ import annotations

import itertools
import json
import math
import os
import signal
import sys
import threading
import time
from pathlib import Path

import numpy as np

from comanip.bench import Wire
from comanip.bench.sensor import ForceSensor
from comanip.bench.stage import round_to_resolution
from comanip.engine import bench_generators, initial_positions, sensor_records
from comanip.hardware.netft import NetFTServer
from comanip.hardware.stage import STAGE_PROTOCOLS, SimulatedStage, StageServer
from comanip.scenarios import Scenario, as_scenario

__all__ = ["Bench", "WatchedStage", "add_arguments", "run"]

ARMS = ("leader", "follower")


def record_sensor(model: np.ndarray, state: np.ndarray, rng: np.random.Generator,
                  aux_rng: np.random.Generator) -> ForceSensor:
    """A :class:`ForceSensor` holding a sensor's records (one-element
    :data:`~comanip.bench.sensor.SENSOR_MODEL` and :data:`~comanip.bench.sensor.SENSOR_STATE`
    arrays, as :func:`comanip.engine.sensor_records` makes them) and its two generators: a
    bench box then reads as the in-process episode's sensor does."""
    m, st = model[0], state[0]
    sensor = ForceSensor(m["noise"], rng, m["quantum"], st["bias"], m["averaging"], m["drift"], m["spike_rate"],
                         m["spike"], m["dropout_rate"], m["saturation"], aux_rng=aux_rng)
    sensor.model, sensor.state = model, state
    return sensor


class WatchedStage(SimulatedStage):
    """A :class:`SimulatedStage` that tells the bench after every move and counts stops."""

    def __init__(self, *args, on_move=None, **kwargs):
        self.stop_count = 0
        self._on_move = on_move
        super().__init__(*args, **kwargs)

    def move_to(self, target_um) -> None:
        super().move_to(target_um)
        if self._on_move is not None:
            self._on_move()

    def move_by(self, delta_um) -> None:
        super().move_by(delta_um)
        if self._on_move is not None:
            self._on_move()

    def stop(self) -> None:
        with self._lock:
            self.stop_count += 1


def _vec(v) -> list[float]:
    return [round(float(x), 6) for x in v]


class _SharedPositions:
    """The two stages' true positions (um, bench frame) in shared memory, for sensor processes.

    Layout: ``[seq, x_a (3), x_b (3)]``; a writer makes ``seq`` odd while it writes (a
    sequence lock), so that a reader never takes half an update.
    """

    def __init__(self, name: str | None = None):
        from multiprocessing import shared_memory
        self._shm = shared_memory.SharedMemory(name=name, create=name is None, size=7 * 8)
        self.name = self._shm.name
        self._a = np.ndarray((7,), np.float64, buffer=self._shm.buf)
        if name is None:
            self._a[:] = 0.0

    def write(self, x_a: np.ndarray, x_b: np.ndarray) -> None:
        a = self._a
        a[0] += 1.0
        a[1:4], a[4:7] = x_a, x_b
        a[0] += 1.0

    def read(self) -> tuple[np.ndarray, np.ndarray]:
        a = self._a
        while True:
            s1 = a[0]
            v = a[1:7].copy()
            if s1 == a[0] and s1 % 2 == 0:
                return v[:3], v[3:]

    def close(self, unlink: bool = False) -> None:
        self._a = None
        self._shm.close()
        if unlink:
            try:
                self._shm.unlink()
            except FileNotFoundError:     # the other sensor process unlinked it first
                pass


def _sensor_process(conn, shm_name: str, wire: Wire, sensor: ForceSensor, sign: float, host: str, port: int,
                    rate_hz: float, parent_pid: int) -> None:
    """One arm's simulated Net F/T box in a process of its own (its own interpreter lock).

    It ends on a message or EOF from the bench, on SIGTERM or SIGINT, and when the bench
    process is gone (:func:`~comanip.lifeline.die_with_parent`); in that last case
    the bench cannot unlink the shared positions, so this process does."""
    from comanip.lifeline import die_with_parent

    def on_signal(signum, _frame):
        raise SystemExit(128 + signum)

    for sig in (signal.SIGINT, signal.SIGTERM):     # not the bench's handlers, inherited at the fork
        signal.signal(sig, on_signal)
    die_with_parent(parent_pid)
    shared = _SharedPositions(shm_name)
    server = None
    try:
        def source():
            xa, xb = shared.read()
            return sensor.read(sign * wire.force_on_follower(xa, xb))
        server = NetFTServer(host, port, source=source, rate_hz=rate_hz).start()
        conn.send(tuple(server.address))
        while not conn.poll(0.1):
            if os.getppid() != parent_pid:
                break
        else:
            conn.recv()                  # anything, or EOF: stop
    except (EOFError, KeyboardInterrupt, BrokenPipeError):
        pass
    finally:
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, signal.SIG_IGN)
        if server is not None:
            server.close()
        shared.close(unlink=os.getppid() != parent_pid)     # the bench is gone: nobody else will
        conn.close()


class _ProcessBox:
    """A sensor endpoint served by :func:`_sensor_process`; offers ``address`` and ``close``."""

    def __init__(self, shared: _SharedPositions, wire, sensor, sign, host, port, rate_hz):
        import multiprocessing as mp
        ctx = mp.get_context("fork")
        self._conn, child = ctx.Pipe()
        self._proc = ctx.Process(target=_sensor_process, name="comanip-bench-sensor", daemon=True,
                                 args=(child, shared.name, wire, sensor, sign, host, port, rate_hz, os.getpid()))
        self._proc.start()
        child.close()
        if not self._conn.poll(10.0):
            self.close()
            raise RuntimeError("a sensor process did not start within 10 s")
        self.address = self._conn.recv()

    def close(self) -> None:
        try:
            self._conn.send("stop")
        except (BrokenPipeError, OSError):
            pass
        self._proc.join(timeout=2.0)
        if self._proc.is_alive():
            self._proc.terminate()
            self._proc.join(timeout=1.0)
        self._conn.close()


class Bench:
    """The simulated bench: both arms' sensors and stages over sockets, and the true state.

    ``scenario`` (a :class:`Scenario` or a name), ``seed`` (default: the scenario's),
    ``host`` to listen on, ``rate_hz`` of the physics/log thread, ``sensor_rate_hz`` of
    each simulated Net F/T box, ``log_path`` for the JSONL true-state log (None: no log),
    ``ports`` an optional ``{"leader": {"sensor": p, "stage": p}, ...}`` of fixed ports
    (0 or missing: ephemeral). With ``sensor_processes`` each arm's sensor box streams from a
    process of its own, reading the stages' positions from shared memory, so that the sensor
    streams do not hold up the stage servers (Python runs one thread of a process at a time).
    ``stage_protocol``: ``"line"`` (the line protocol, :class:`StageServer`) or ``"ds102"``
    (:class:`~comanip.hardware.ds102_sim.DS102Server`, with the
    :class:`~comanip.hardware.ds102_sim.DS102Controller` keywords ``ds102``: axis map, pulses).
    ``start()`` binds everything; :attr:`addresses` then says where.
    """

    def __init__(self, scenario: Scenario | str = "paper", seed: int | None = None, *,
                 host: str = "127.0.0.1", rate_hz: float = 200.0, sensor_rate_hz: float = 1000.0,
                 log_path: str | Path | None = None, ports: dict | None = None,
                 sensor_processes: bool = False, stage_protocol: str = "line", ds102: dict | None = None):
        self.scenario = as_scenario(scenario)
        s = self.scenario
        self.seed = s.seed if seed is None else int(seed)
        self.host = host
        self.rate_hz = float(rate_hz)
        if not (math.isfinite(self.rate_hz) and self.rate_hz > 0):
            raise ValueError(f"rate_hz: expected a positive number, got {rate_hz!r}")
        self.sensor_rate_hz = float(sensor_rate_hz)
        self.log_path = Path(log_path) if log_path is not None else None
        self._ports = ports or {}
        self.sensor_processes = bool(sensor_processes)
        if stage_protocol not in STAGE_PROTOCOLS:
            raise ValueError(f"stage_protocol: expected one of {', '.join(STAGE_PROTOCOLS)}, got {stage_protocol!r}")
        self.stage_protocol = stage_protocol
        self._ds102 = dict(ds102 or {})
        self._shared: _SharedPositions | None = None
        # The bench of an episode, built as comanip.engine builds it (Episode): the grippers'
        # start, the generators of SeedSequence(seed) and the scenario's sensor records.
        self.wire = Wire(s.wire.stiffness, s.wire.natural_length)
        x_a0, x_b0 = initial_positions(s)
        travel = [[-s.stage.travel_um, s.stage.travel_um]] * 3
        res = max(s.stage.resolution_um, 1e-6)
        self._lock = threading.Lock()
        # The follower's stage starts on its step grid; the sub-step remainder goes into where its
        # zero lies, so the bench starts at exactly the scenario's initial force.
        own_b0 = round_to_resolution(x_b0 - np.asarray(s.follower.frame_offset_um, float), res)
        self.offset_b = x_b0 - own_b0
        self.stages = {
            "leader": WatchedStage(x_a0, travel, res, on_move=self._on_move),
            "follower": WatchedStage(own_b0, travel, res, on_move=self._on_move),
        }
        rng_a, rng_b, aux_a, aux_b, _rng_faults = bench_generators(self.seed)   # no faults here
        model, state = sensor_records(s)
        self.sensors = {"leader": record_sensor(model, state, rng_a, aux_a),
                        "follower": record_sensor(model, state.copy(), rng_b, aux_b)}
        f0 = self.true_force()
        self._peak = float(np.linalg.norm(f0))
        self._peak_since_row = self._peak
        self.netft: dict[str, NetFTServer] = {}
        self.stage_servers: dict = {}      # arm -> StageServer or DS102Server
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._log_fh = None
        self._t0 = 0.0
        self.rows = 0

    # -- physics

    def true_positions(self) -> tuple[np.ndarray, np.ndarray]:
        """``(x_a, x_b)`` (um) in the bench frame, now."""
        return (self.stages["leader"].get_position(),
                self.stages["follower"].get_position() + self.offset_b)

    def true_force(self) -> np.ndarray:
        """The true force on the follower (mN) for the stages' positions now."""
        xa, xb = self.true_positions()
        return self.wire.force_on_follower(xa, xb)

    def _on_move(self) -> None:
        if self._shared is not None:
            with self._lock:
                self._shared.write(*self.true_positions())
        n = float(np.linalg.norm(self.true_force()))
        with self._lock:
            self._peak = max(self._peak, n)
            self._peak_since_row = max(self._peak_since_row, n)

    @property
    def peak_force_mN(self) -> float:
        """The largest true |F| (mN) of any state since the bench was made."""
        with self._lock:
            return self._peak

    def _source(self, arm: str):
        sensor = self.sensors[arm]
        sign = 1.0 if arm == "follower" else -1.0

        def source():
            return sensor.read(sign * self.true_force())
        return source

    def state(self) -> dict:
        """The true state now, as logged."""
        xa, xb = self.true_positions()
        f = self.wire.force_on_follower(xa, xb)
        a, b = self.stages["leader"], self.stages["follower"]
        return {"x_a": _vec(xa), "x_b": _vec(xb), "force_b": _vec(f),
                "force_norm": round(float(np.linalg.norm(f)), 6),
                "moves_a": a.move_count, "moves_b": b.move_count,
                "stops_a": a.stop_count, "stops_b": b.stop_count}

    # -- lifecycle

    def start(self) -> "Bench":
        """Bind every endpoint, open the log and start the physics thread; returns self."""
        if self._thread is not None:
            raise RuntimeError("Bench already started")
        try:
            if self.sensor_processes:       # before any thread of ours starts: the processes fork
                self._shared = _SharedPositions()
                self._shared.write(*self.true_positions())
                for arm in ARMS:
                    sign = 1.0 if arm == "follower" else -1.0
                    self.netft[arm] = _ProcessBox(self._shared, self.wire, self.sensors[arm], sign, self.host,
                                                  int(self._ports.get(arm, {}).get("sensor", 0)),
                                                  self.sensor_rate_hz)
            for arm in ARMS:
                ports = self._ports.get(arm, {})
                if not self.sensor_processes:
                    self.netft[arm] = NetFTServer(self.host, int(ports.get("sensor", 0)),
                                                  source=self._source(arm), rate_hz=self.sensor_rate_hz).start()
                self.stage_servers[arm] = self._stage_server(arm, int(ports.get("stage", 0)))
            if self.log_path is not None:
                self.log_path.parent.mkdir(parents=True, exist_ok=True)
                self._log_fh = self.log_path.open("a", encoding="utf-8")
        except BaseException:
            self.close()
            raise
        self._t0 = time.monotonic()
        self._write({"event": "start", "wall": time.time(), "scenario": self.scenario.name, "seed": self.seed,
                     "rate_hz": self.rate_hz, "sensor_rate_hz": self.sensor_rate_hz,
                     "addresses": self.addresses, **self.state()})
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="Bench:physics", daemon=True)
        self._thread.start()
        return self

    def _stage_server(self, arm: str, port: int):
        if self.stage_protocol == "ds102":
            from comanip.hardware.ds102_sim import DS102Server
            return DS102Server(self.stages[arm], self.host, port, **self._ds102)
        return StageServer(self.stages[arm], self.host, port)

    @property
    def addresses(self) -> dict:
        """``{"leader": {"sensor": [host, port], "stage": [host, port]}, "follower": {...}}``."""
        return {arm: {"sensor": list(self.netft[arm].address), "stage": list(self.stage_servers[arm].address)}
                for arm in ARMS if arm in self.netft and arm in self.stage_servers}

    def stage_url(self, arm: str) -> str:
        """``socket://host:port`` of an arm's stage endpoint."""
        return self.stage_servers[arm].url

    def _write(self, row: dict) -> None:
        if self._log_fh is None:
            return
        row = {"t": round(time.monotonic() - self._t0, 6), **row}
        self._log_fh.write(json.dumps(row) + "\n")
        self._log_fh.flush()

    def _run(self) -> None:
        period = 1.0 / self.rate_hz
        next_t = time.monotonic()
        while not self._stop.is_set():
            st = self.state()
            with self._lock:
                peak, self._peak_since_row = self._peak_since_row, st["force_norm"]
            self._write({"event": "state", **st, "peak_mN": round(max(peak, st["force_norm"]), 6)})
            self.rows += 1
            next_t += period
            now = time.monotonic()
            if next_t < now - 10 * period:
                next_t = now  # fell far behind: resume the rate, don't burst
            self._stop.wait(max(next_t - now, 0.0))

    def close(self) -> None:
        """Stop the physics thread and every server, write the stop line; safe to call twice."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
            self._write({"event": "stop", "wall": time.time(), **self.state(), "peak_force_mN": self.peak_force_mN})
        for server in list(self.stage_servers.values()) + list(self.netft.values()):
            server.close()
        self.stage_servers, self.netft = {}, {}
        if self._shared is not None:
            self._shared.close(unlink=True)
            self._shared = None
        if self._log_fh is not None:
            self._log_fh.close()
            self._log_fh = None

    def __enter__(self) -> "Bench":
        if self._thread is None:
            self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.close()


#: The longest line (characters) of a JSONL log that :func:`read_log` takes: a record is a few KB.
LOG_LINE_MAX = 1_000_000


def read_log(path: str | Path) -> list[dict]:
    """The rows of a JSONL log (the bench's or an agent's); a torn line (a crash mid-write) is
    skipped. ValueError naming the file for anything that is no such log: a line that is JSON
    but not an object, one longer than :data:`LOG_LINE_MAX`, or text that is not UTF-8."""
    rows = []
    with Path(path).open(encoding="utf-8") as fh:
        for number in itertools.count(1):
            try:
                line = fh.readline(LOG_LINE_MAX + 2)         # the line and its newline
            except UnicodeDecodeError:
                raise ValueError(f"{path}: not a text log (not UTF-8 near line {number})") from None
            if not line:
                break
            if len(line.rstrip("\n")) > LOG_LINE_MAX:
                raise ValueError(f"{path}: line {number} is longer than {LOG_LINE_MAX:,} characters: not a log")
            try:
                row = json.loads(line)
            except json.JSONDecodeError:
                continue
            if not isinstance(row, dict):
                raise ValueError(f"{path}: line {number} is not a log record (a JSON object)")
            rows.append(row)
    return rows


# --------------------------------------------------------------------------- CLI

def add_arguments(p) -> None:
    from comanip.commands._common import add_scenario_arguments
    add_scenario_arguments(p)
    p.add_argument("--host", default="127.0.0.1", help="address to listen on (default: %(default)s)")
    p.add_argument("--rate", type=float, default=200.0, help="physics/log rate in Hz (default: %(default)s)")
    p.add_argument("--sensor-rate", type=float, default=1000.0,
                   help="records per second of each simulated Net F/T box (default: %(default)s)")
    p.add_argument("--log", default=None, help="true-state log (JSON Lines, appended; default: none)")
    p.add_argument("--ports-file", default=None, help="also write the addresses as JSON to this file")
    p.add_argument("--realtime", action="store_true",
                   help="ask for SCHED_FIFO scheduling (best effort; needs the privilege)")
    p.add_argument("--duration", type=float, default=None, help="stop after this many seconds (default: run until signalled)")
    p.add_argument("--sensor-threads", action="store_true",
                   help="stream the sensors from threads of this process, not from processes of their own")
    p.add_argument("--stage-protocol", choices=STAGE_PROTOCOLS, default="line",
                   help="what the stage endpoints speak: comanip's line protocol (the default) or a "
                        "simulated Suruga Seiki DS102 controller's dialect (agent --stage-protocol ds102)")
    from comanip.hardware.ds102_sim import add_arguments as add_ds102_arguments
    add_ds102_arguments(p)


def check_arguments(args) -> None:
    """One-line :class:`~comanip.config.ConfigError` for a bad option, before anything starts."""
    from comanip.hardware import options
    options.number("--rate", args.rate, 0, 10_000, low_open=True, unit="Hz")
    options.number("--sensor-rate", args.sensor_rate, 0, 100_000, low_open=True, unit="Hz")
    options.number("--duration", args.duration, 0, 1e7, unit="s (at most about 116 days)")
    options.output_file("--ports-file", args.ports_file)
    options.append_file("--log", args.log)
    options.listen_host("--host", args.host)
    if getattr(args, "stage_protocol", "line") == "ds102":
        from comanip.hardware.ds102_sim import server_options
        server_options(args)


def run(args) -> int:
    from comanip.commands._common import scenario_from_args
    from comanip.files import write_text
    check_arguments(args)
    scenario = scenario_from_args(args)
    if args.realtime:
        from comanip.hardware.agent import set_realtime
        set_realtime()
    stop = threading.Event()

    def on_signal(signum, _frame):
        stop.set()

    old = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        ds102 = None
        if args.stage_protocol == "ds102":
            from comanip.hardware.ds102_sim import server_options
            ds102 = server_options(args)
        bench = Bench(scenario, args.seed, host=args.host, rate_hz=args.rate, sensor_rate_hz=args.sensor_rate,
                      log_path=args.log, sensor_processes=not args.sensor_threads,
                      stage_protocol=args.stage_protocol, ds102=ds102).start()
        try:
            from comanip.lifeline import from_environment
            from_environment()        # started by `comanip demo`: end with it (after the fork of the sensors)
            addresses = bench.addresses
            line = json.dumps({"pid": os.getpid(), "stage_protocol": args.stage_protocol, **addresses})
            if args.ports_file:
                try:
                    write_text(args.ports_file, line + "\n")   # readers never see half a file
                except OSError as e:
                    from comanip.config import ConfigError
                    raise ConfigError(f"--ports-file {args.ports_file}: {e.strerror or e}") from None
            print(line, flush=True)
            deadline = None if args.duration is None else time.monotonic() + args.duration
            while not stop.is_set():
                if deadline is not None and time.monotonic() >= deadline:
                    break
                stop.wait(0.1)
        finally:
            bench.close()
        print(json.dumps({"event": "stopped", "peak_force_mN": bench.peak_force_mN}), flush=True)
    finally:
        for sig, handler in old.items():
            signal.signal(sig, handler)
    return 0


if __name__ == "__main__":  # pragma: no cover
    from comanip.cli import main
    sys.exit(main(["bench", *sys.argv[1:]]))
