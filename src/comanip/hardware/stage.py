"""Motorised 3-axis stages: the :class:`Stage` protocol, a simulated stage and a line protocol.

Positions, moves, limits and resolution are in um (micrometres). Travel limits are
checked before anything is sent: a move whose target leaves the travel range raises
:class:`TravelLimitError` and nothing moves; a non-finite or wrongly shaped vector
raises ValueError and nothing moves.

The line protocol
-----------------
ASCII over a serial line or a TCP socket, one request per line, one reply line per
request, every line ending in ``\\n`` (a ``\\r`` before it is ignored). Commands are
upper case, words are separated by spaces. Numbers are decimal (``12``, ``-0.05``,
``2.5e3``); ``nan``, ``inf``, ``0x10``, ``1_0`` and anything else are refused. A request
line is at most 256 bytes including its ``\\n``. A server closes a connection idle for
longer than its idle timeout (60 s by default); with all its connections in use, it closes
the one idle the longest if that has been idle for a second or more (``ERR idle`` on it)
and serves the new one, else it answers the new one ``ERR busy`` and closes it: idle
connections never lock a controller's program out for longer than a second.

=====================  =====================================  ==============================
request                meaning                                reply
=====================  =====================================  ==============================
``MOVR dx dy dz``      move by this vector (um), relative to  ``OK`` or ``ERR <reason>``
                       the position ``POS?`` reports
``MOVA x y z``         move to this position (um)             ``OK`` or ``ERR <reason>``
``MOVW x y z``         move to this position (um) and answer  ``POS x y z`` or ``ERR <reason>``
                       when the motion is over, with where
                       the stage then is (one round trip for
                       a planning cycle's move, wait and
                       read-back)
``POS?``               where the stage is (um)                ``POS x y z``
``MOV?``               whether an axis is still moving        ``MOV 1`` or ``MOV 0``
``STOP``               stop all axes now                      ``OK``
``LIM?``               travel range per axis (um)             ``LIM xlo xhi ylo yhi zlo zhi``
=====================  =====================================  ==============================

A move outside the travel range is answered ``ERR travel <axis and limit>`` and
nothing moves; any other refusal is ``ERR <reason>`` (``ERR syntax ...``,
``ERR unknown command ...``, ``ERR line too long``, ``ERR stage ...``).

Public pieces: :class:`Stage`, :class:`SimulatedStage`, :class:`LineStageDriver` (a
client over pyserial, so it runs on ``socket://host:port`` or a real serial port),
:class:`StageServer` (the protocol over TCP in front of any stage), the errors
:class:`StageError`, :class:`TravelLimitError`, :class:`StageProtocolError`,
:class:`StageTimeout`, and :func:`check_travel`.
"""

from __future__ import annotations

import dataclasses
import math
import re
import select
import socket
import threading
import time
from typing import Any, Protocol, runtime_checkable

import numpy as np

from comanip.bench.stage import round_to_resolution

__all__ = [
    "AXES",
    "MAX_LINE_BYTES",
    "Stage",
    "StageError",
    "TravelLimitError",
    "StageProtocolError",
    "StageTimeout",
    "check_travel",
    "SimulatedStage",
    "LineStageDriver",
    "StageServerStats",
    "StageServer",
]

AXES = ("x", "y", "z")
MAX_LINE_BYTES = 256
DEFAULT_TRAVEL_UM = ((-25000.0, 25000.0),) * 3

_NUMBER = re.compile(r"[+-]?(?:\d+(?:\.\d*)?|\.\d+)(?:[eE][+-]?\d+)?")


class StageError(Exception):
    """A stage refused a request or could not be reached."""


class TravelLimitError(StageError):
    """A move's target lies outside the stage's travel range; nothing moved."""


class StageProtocolError(StageError):
    """A controller's reply did not follow the line protocol."""


class StageTimeout(StageError, TimeoutError):
    """A controller did not answer, or a move did not end, within the timeout."""


@runtime_checkable
class Stage(Protocol):
    """What the planners and the bench need from a 3-axis stage (um throughout)."""

    @property
    def travel_um(self) -> np.ndarray:
        """(3, 2) travel range: low and high limit per axis (um)."""
        ...

    def move_by(self, delta_um) -> None:
        """Move by the (3,) vector ``delta_um`` (um)."""
        ...

    def move_to(self, target_um) -> None:
        """Move to the (3,) position ``target_um`` (um)."""
        ...

    def get_position(self) -> np.ndarray:
        """The (3,) position (um)."""
        ...

    def is_moving(self) -> bool:
        """True while an axis is moving."""
        ...

    def wait_move(self, timeout_s: float) -> None:
        """Return when no axis moves; :class:`StageTimeout` after ``timeout_s`` (s)."""
        ...

    def stop(self) -> None:
        """Stop all axes now."""
        ...


# --------------------------------------------------------------------------- checks

def _vec3(name: str, value: Any) -> np.ndarray:
    try:
        v = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected 3 numbers (um), got {value!r}") from None
    if v.shape != (3,):
        raise ValueError(f"{name}: expected shape (3,), got {v.shape}")
    if not np.all(np.isfinite(v)):
        raise ValueError(f"{name}: must be finite, got {v.tolist()}")
    return v


def _travel(value: Any) -> np.ndarray:
    try:
        t = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"travel_um: expected (3, 2) limits (um), got {value!r}") from None
    if t.shape != (3, 2):
        raise ValueError(f"travel_um: expected shape (3, 2), got {t.shape}")
    if not np.all(np.isfinite(t)):
        raise ValueError(f"travel_um: must be finite, got {t.tolist()}")
    for axis, (low, high) in zip(AXES, t):
        if not low < high:
            raise ValueError(f"travel_um: axis {axis} needs low < high, got {low:g} .. {high:g}")
    return t


def check_travel(target_um: Any, travel_um: Any) -> np.ndarray:
    """The target as a (3,) array (um) if it lies inside ``travel_um`` ((3, 2), um).

    ValueError for a non-finite or wrongly shaped target; :class:`TravelLimitError`
    naming the first axis and limit it crosses otherwise.
    """
    target = _vec3("target_um", target_um)
    travel = np.asarray(travel_um, dtype=float)
    for axis, x, (low, high) in zip(AXES, target, travel):
        if x < low:
            raise TravelLimitError(f"axis {axis}: target {x:g} um is below the travel limit {low:g} um")
        if x > high:
            raise TravelLimitError(f"axis {axis}: target {x:g} um is above the travel limit {high:g} um")
    return target


def _fmt(x: float) -> str:
    return repr(float(x))


def _one_line(text: str, limit: int = 200) -> str:
    return " ".join(str(text).split())[:limit]


# --------------------------------------------------------------------------- simulated stage

class SimulatedStage:
    """An in-process stage that moves instantly to each target, quantised to ``resolution_um``.

    ``position_um``: (3,) start (um), inside ``travel_um``; ``travel_um``: (3, 2) low
    and high limit per axis (um); ``resolution_um``: the step (um) a target is rounded
    to (at least 1e-6 um). ``move_count`` counts the moves carried out. Safe to share
    between threads (a :class:`StageServer` thread and the bench).
    """

    def __init__(self, position_um=(0.0, 0.0, 0.0), travel_um=DEFAULT_TRAVEL_UM,
                 resolution_um: float = 0.05):
        self._travel = _travel(travel_um)
        res = float(resolution_um)
        if not (math.isfinite(res) and res >= 1e-6):
            raise ValueError(f"resolution_um: expected a finite number >= 1e-6 um, got {resolution_um!r}")
        self.resolution_um = res
        try:
            start = check_travel(_vec3("position_um", position_um), self._travel)
        except TravelLimitError as e:
            raise ValueError(f"position_um: {e}") from None
        self._lock = threading.Lock()
        self._position = self._quantise(start)
        self.move_count = 0

    @property
    def travel_um(self) -> np.ndarray:
        """(3, 2) travel range (um), a copy."""
        return self._travel.copy()

    def _quantise(self, target: np.ndarray) -> np.ndarray:
        # the bench's stage rounding (comanip.bench.stage, as the in-process episode's stages
        # round); the read-back to 1e-9 um, as a controller reports it, drops the float noise
        # of k * resolution (0.15000000000000002)
        q = np.round(round_to_resolution(np.asarray(target, dtype=float), self.resolution_um), 9)
        # a limit need not sit on the step grid: never round past it
        return np.clip(q, self._travel[:, 0], self._travel[:, 1])

    def move_to(self, target_um) -> None:
        """Move to ``target_um`` (3,) (um), rounded to the resolution."""
        target = check_travel(target_um, self._travel)
        with self._lock:
            self._position = self._quantise(target)
            self.move_count += 1

    def move_by(self, delta_um) -> None:
        """Move by ``delta_um`` (3,) (um) from the current position."""
        delta = _vec3("delta_um", delta_um)
        with self._lock:
            target = check_travel(self._position + delta, self._travel)
            self._position = self._quantise(target)
            self.move_count += 1

    def get_position(self) -> np.ndarray:
        """The (3,) position (um), a copy."""
        with self._lock:
            return self._position.copy()

    def is_moving(self) -> bool:
        """Always False: moves end as they start."""
        return False

    def wait_move(self, timeout_s: float = 0.0) -> None:
        """Returns at once: moves end as they start."""

    def stop(self) -> None:
        """Nothing to stop."""

    def __repr__(self) -> str:
        return f"SimulatedStage(position_um={self.get_position().tolist()}, resolution_um={self.resolution_um:g})"


# --------------------------------------------------------------------------- the protocol

def _parse_numbers(words: list[str], n: int, what: str) -> np.ndarray:
    if len(words) != n:
        raise ValueError(f"{what}: expected {n} numbers, got {len(words)}")
    for w in words:
        if not _NUMBER.fullmatch(w):
            raise ValueError(f"{what}: not a number: {w[:32]!r}")
    values = np.array([float(w) for w in words])
    if not np.all(np.isfinite(values)):
        raise ValueError(f"{what}: numbers must be finite")
    return values


#: How long (s) a server waits for a ``MOVW`` motion to end before it answers with an error.
MOVW_TIMEOUT_S = 10.0


def _answer(stage: Stage, line: str) -> tuple[str, bool]:
    """The reply to one request line, and whether it was a move request."""
    words = line.split()
    if not words:
        return "ERR syntax empty line", False
    cmd, args = words[0], words[1:]
    if cmd in ("MOVR", "MOVA", "MOVW"):
        try:
            vector = _parse_numbers(args, 3, cmd)
        except ValueError as e:
            return f"ERR syntax {e}", True
        try:
            if cmd == "MOVR":
                stage.move_by(vector)
            else:
                stage.move_to(vector)
            if cmd == "MOVW":
                stage.wait_move(MOVW_TIMEOUT_S)
                return "POS " + " ".join(_fmt(x) for x in stage.get_position()), True
        except TravelLimitError as e:
            return f"ERR travel {_one_line(e)}", True
        except ValueError as e:
            return f"ERR syntax {_one_line(e)}", True
        return "OK", True
    if args and cmd in ("POS?", "MOV?", "STOP", "LIM?"):
        return f"ERR syntax {cmd} takes no arguments", False
    if cmd == "POS?":
        return "POS " + " ".join(_fmt(x) for x in stage.get_position()), False
    if cmd == "MOV?":
        return f"MOV {1 if stage.is_moving() else 0}", False
    if cmd == "STOP":
        stage.stop()
        return "OK", False
    if cmd == "LIM?":
        return "LIM " + " ".join(_fmt(x) for x in np.asarray(stage.travel_um, dtype=float).reshape(-1)), False
    return f"ERR unknown command {cmd[:32]!r}", False


# --------------------------------------------------------------------------- driver

class LineStageDriver:
    """A :class:`Stage` behind a controller that speaks the line protocol of this module.

    ``url`` is anything ``serial.serial_for_url`` opens: ``socket://127.0.0.1:PORT``
    for a :class:`StageServer`, ``/dev/ttyUSB0`` for a real controller (``baudrate``
    then applies), ``loop://`` for a port that only hears itself. ``timeout_s`` (s)
    bounds each reply. ``port`` lets a test pass an already open serial-like object
    (``write``, ``read_until``, ``reset_input_buffer``, ``close``) instead of a url.

    Reads ``LIM?`` on connecting and refuses a move whose target leaves that range
    before sending anything (:class:`TravelLimitError`). A relative move asks ``POS?``
    first to know its target. ``ERR`` replies raise :class:`StageError` (or
    :class:`TravelLimitError` for ``ERR travel``), replies that break the protocol
    :class:`StageProtocolError`, silence :class:`StageTimeout`. Safe to share
    between threads: one request is in flight at a time.
    """

    def __init__(self, url: str | None = None, timeout_s: float = 1.0, *, baudrate: int = 115200,
                 port: Any = None, poll_s: float = 0.01):
        t = float(timeout_s)
        if not (math.isfinite(t) and t > 0):
            raise ValueError(f"timeout_s: expected a positive finite number, got {timeout_s!r}")
        self.timeout_s = t
        self.poll_s = float(poll_s)
        if (url is None) == (port is None):
            raise ValueError("LineStageDriver: give exactly one of url or port")
        if port is None:
            try:
                import serial  # pyserial: the 'hardware' extra
            except ImportError:
                raise ImportError("LineStageDriver needs pyserial: pip install 'comanip[hardware]'") from None

            port = serial.serial_for_url(url, baudrate=baudrate, timeout=t, write_timeout=t)
        self._port = port
        self._url = url if url is not None else repr(port)
        self._lock = threading.Lock()
        self._closed = False
        try:
            self._travel = self._read_limits()
        except BaseException:
            self.close()
            raise

    # -- one exchange

    def _exchange(self, request: str, timeout_s: float | None = None) -> str:
        if self._closed:
            raise StageError("LineStageDriver is closed")
        data = (request + "\n").encode("ascii")
        wait = self.timeout_s if timeout_s is None else max(float(timeout_s), self.timeout_s)
        with self._lock:
            try:
                self._port.reset_input_buffer()  # a late reply to an earlier request is stale
                self._port.write(data)
                if wait != self.timeout_s:       # a request that waits for motion (MOVW)
                    self._port.timeout = wait
                try:
                    raw = self._port.read_until(b"\n", MAX_LINE_BYTES)
                finally:
                    if wait != self.timeout_s:
                        self._port.timeout = self.timeout_s
            except StageError:
                raise
            except Exception as e:
                raise StageError(f"stage at {self._url}: {_one_line(e)}") from e
        if not raw.endswith(b"\n"):
            if len(raw) >= MAX_LINE_BYTES:
                raise StageProtocolError(f"reply to {request!r} longer than {MAX_LINE_BYTES} bytes")
            raise StageTimeout(f"no reply to {request!r} from {self._url} within {wait:g} s")
        try:
            reply = raw.decode("ascii").strip()
        except UnicodeDecodeError:
            raise StageProtocolError(f"reply to {request!r} is not ASCII: {raw[:40]!r}") from None
        if reply.startswith("ERR"):
            reason = reply[3:].strip()
            if reason.startswith("travel"):
                raise TravelLimitError(reason[len("travel"):].strip() or reply)
            raise StageError(f"stage refused {request!r}: {reason or 'no reason given'}")
        return reply

    def _expect(self, request: str, keyword: str, n: int, timeout_s: float | None = None) -> list[str]:
        reply = self._exchange(request, timeout_s)
        words = reply.split()
        if not words or words[0] != keyword or len(words) != n + 1:
            raise StageProtocolError(f"reply to {request!r} should be '{keyword}' and {n} values, got {reply[:60]!r}")
        return words[1:]

    def _numbers(self, request: str, keyword: str, n: int, timeout_s: float | None = None) -> np.ndarray:
        words = self._expect(request, keyword, n, timeout_s)
        try:
            return _parse_numbers(words, n, keyword)
        except ValueError as e:
            raise StageProtocolError(f"reply to {request!r}: {e}") from None

    def _read_limits(self) -> np.ndarray:
        values = self._numbers("LIM?", "LIM", 6)
        try:
            return _travel(values.reshape(3, 2))
        except ValueError as e:
            raise StageProtocolError(f"reply to 'LIM?': {e}") from None

    def _ok(self, request: str) -> None:
        reply = self._exchange(request)
        if reply != "OK":
            raise StageProtocolError(f"reply to {request!r} should be 'OK', got {reply[:60]!r}")

    # -- the Stage protocol

    @property
    def travel_um(self) -> np.ndarray:
        """(3, 2) travel range (um) the controller reported on connecting, a copy."""
        return self._travel.copy()

    def get_position(self) -> np.ndarray:
        """The (3,) position (um) from ``POS?``."""
        return self._numbers("POS?", "POS", 3)

    def move_to(self, target_um) -> None:
        """``MOVA``: move to ``target_um`` (3,) (um), checked against the travel range first."""
        target = check_travel(target_um, self._travel)
        self._ok("MOVA " + " ".join(_fmt(x) for x in target))

    def move_to_and_wait(self, target_um, timeout_s: float | None = None) -> np.ndarray:
        """``MOVW``: move to ``target_um`` (3,) (um), checked against the travel range first, and
        return the (3,) position (um) the controller reports once the motion is over, waiting
        up to ``timeout_s`` (s; default the driver's) for that reply. While it waits, the
        connection carries nothing else: a ``STOP`` sent from another thread waits too."""
        target = check_travel(target_um, self._travel)
        return self._numbers("MOVW " + " ".join(_fmt(x) for x in target), "POS", 3, timeout_s)

    def move_by(self, delta_um) -> None:
        """``MOVR``: move by ``delta_um`` (3,) (um); the target is checked before sending."""
        delta = _vec3("delta_um", delta_um)
        check_travel(self.get_position() + delta, self._travel)
        self._ok("MOVR " + " ".join(_fmt(x) for x in delta))

    def is_moving(self) -> bool:
        """``MOV?``: True while an axis moves."""
        (flag,) = self._expect("MOV?", "MOV", 1)
        if flag not in ("0", "1"):
            raise StageProtocolError(f"reply to 'MOV?' should be 'MOV 0' or 'MOV 1', got 'MOV {flag[:20]}'")
        return flag == "1"

    def wait_move(self, timeout_s: float) -> None:
        """Poll ``MOV?`` every ``poll_s`` (s) until no axis moves; :class:`StageTimeout` after ``timeout_s`` (s)."""
        timeout = float(timeout_s)
        if not (math.isfinite(timeout) and timeout >= 0):
            raise ValueError(f"timeout_s: expected a finite number >= 0, got {timeout_s!r}")
        deadline = time.monotonic() + timeout
        while self.is_moving():
            if time.monotonic() >= deadline:
                raise StageTimeout(f"stage at {self._url} still moving after {timeout:g} s")
            time.sleep(self.poll_s)

    def stop(self) -> None:
        """``STOP``: stop all axes now."""
        self._ok("STOP")

    def close(self) -> None:
        """Close the port; safe to call twice."""
        if self._closed:
            return
        self._closed = True
        try:
            self._port.close()
        except Exception:
            pass

    def __enter__(self) -> "LineStageDriver":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"LineStageDriver({self._url!r}, closed={self._closed})"


# --------------------------------------------------------------------------- server

@dataclasses.dataclass(frozen=True)
class StageServerStats:
    """What a :class:`StageServer` has heard: request ``lines`` (long ones too),
    ``move_requests`` (``MOVR``/``MOVA`` lines, refused or not), ``moves`` carried out,
    ``errors`` (``ERR`` replies) and ``connections`` accepted."""

    lines: int
    move_requests: int
    moves: int
    errors: int
    connections: int


class StageServer:
    """The line protocol over TCP in front of a stage, served from daemon threads.

    Listens on ``host`` (127.0.0.1 by default) and ``port`` (0 picks a free one, see
    :attr:`address`); serves up to ``max_clients`` connections at once, one request
    at a time across all of them. Garbage, lines over 256 bytes, non-ASCII bytes and
    non-finite numbers are answered ``ERR ...`` and never reach the stage.

    A connection that sends nothing for ``idle_timeout_s`` (s) is closed. When all
    ``max_clients`` are in use, a new connection takes the place of the one idle the
    longest, if that one has been idle ``evict_idle_s`` (s) or more; otherwise it is
    answered ``ERR busy``.
    """

    def __init__(self, stage: Stage, host: str = "127.0.0.1", port: int = 0, *, max_clients: int = 4,
                 idle_timeout_s: float = 60.0, evict_idle_s: float = 1.0):
        self.stage = stage
        self.max_clients = int(max_clients)
        self.idle_timeout_s = float(idle_timeout_s)
        self.evict_idle_s = float(evict_idle_s)
        for name, v in (("idle_timeout_s", self.idle_timeout_s), ("evict_idle_s", self.evict_idle_s)):
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name}: expected a finite number of seconds >= 0, got {v!r}")
        self._active: dict[socket.socket, float] = {}     # connection -> when it last sent (monotonic s)
        self._clients_lock = threading.Lock()
        self._stage_lock = threading.Lock()
        self._stats_lock = threading.Lock()
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._clients: set[socket.socket] = set()
        self._counts = dict(lines=0, move_requests=0, moves=0, errors=0, connections=0)
        self._listener = socket.create_server((host, port))
        self._listener.setblocking(False)
        self._address = self._listener.getsockname()[:2]
        self._closed = False
        accept = threading.Thread(target=self._accept_loop, name=f"StageServer:{self.address[1]}", daemon=True)
        self._threads.append(accept)
        accept.start()

    @property
    def address(self) -> tuple[str, int]:
        """``(host, port)`` the server listens on (or did, once closed)."""
        return self._address

    @property
    def url(self) -> str:
        """``socket://host:port`` for :class:`LineStageDriver`."""
        host, port = self.address
        return f"socket://{host}:{port}"

    @property
    def stats(self) -> StageServerStats:
        """Counters since construction, see :class:`StageServerStats`."""
        with self._stats_lock:
            return StageServerStats(**self._counts)

    def _count(self, **inc: int) -> None:
        with self._stats_lock:
            for k, v in inc.items():
                self._counts[k] += v

    def _accept_loop(self) -> None:
        while not self._stop.is_set():
            try:
                ready, _, _ = select.select([self._listener], [], [], 0.05)
                if not ready:
                    continue
                conn, _addr = self._listener.accept()
            except (BlockingIOError, InterruptedError):
                continue
            except (OSError, ValueError):
                return
            if self._stop.is_set() or not self._make_room():
                try:
                    conn.sendall(b"ERR busy\n")
                except OSError:
                    pass
                conn.close()
                continue
            self._count(connections=1)
            with self._clients_lock:
                self._clients.add(conn)
                self._active[conn] = time.monotonic()
            t = threading.Thread(target=self._serve, args=(conn,), daemon=True,
                                 name=f"StageServer:{self.address[1]}:client")
            self._threads = [th for th in self._threads if th.is_alive()] + [t]
            t.start()

    def _make_room(self) -> bool:
        """Whether a new connection can be served: a free place, or the longest-idle one's,
        when it has been idle ``evict_idle_s`` or more (it is shut down)."""
        with self._clients_lock:
            if len(self._clients) < self.max_clients:
                return True
            now = time.monotonic()
            oldest = min(self._clients, key=lambda c: self._active.get(c, 0.0), default=None)
            if oldest is None or now - self._active.get(oldest, 0.0) < self.evict_idle_s:
                return False
            self._clients.discard(oldest)
            self._active.pop(oldest, None)
        self._hang_up(oldest, b"ERR idle: closed for a new connection\n")
        return True

    @staticmethod
    def _hang_up(conn: socket.socket, message: bytes) -> None:
        try:
            conn.sendall(message)
        except OSError:
            pass
        try:
            conn.shutdown(socket.SHUT_RDWR)     # its thread sees the end and closes it
        except OSError:
            pass

    def _reply(self, line: bytes) -> bytes:
        self._count(lines=1)
        try:
            text = line.decode("ascii")
        except UnicodeDecodeError:
            reply, moved = "ERR syntax not ASCII", False
        else:
            if not text.isprintable():
                reply, moved = "ERR syntax control characters", False
            else:
                with self._stage_lock:
                    try:
                        reply, moved = _answer(self.stage, text)
                    except Exception as e:  # the stage failed: say so, keep serving
                        reply, moved = f"ERR stage {_one_line(e)}", False
                if text.split()[:1] in (["MOVR"], ["MOVA"], ["MOVW"]):
                    self._count(move_requests=1)
                if moved and (reply == "OK" or reply.startswith("POS")):
                    self._count(moves=1)
        if reply.startswith("ERR"):
            self._count(errors=1)
        return (reply + "\n").encode("ascii", errors="replace")

    def _serve(self, conn: socket.socket) -> None:
        buffer = b""
        discarding = False  # inside a line already answered as too long
        conn.settimeout(0.05)
        try:
            while not self._stop.is_set():
                try:
                    chunk = conn.recv(4096)
                except socket.timeout:
                    with self._clients_lock:
                        last = self._active.get(conn)
                    if last is not None and time.monotonic() - last > self.idle_timeout_s:
                        self._hang_up(conn, b"ERR idle timeout\n")
                        return
                    continue
                except OSError:
                    return
                if not chunk:
                    return
                with self._clients_lock:
                    if conn in self._active:
                        self._active[conn] = time.monotonic()
                buffer += chunk
                out = []
                while True:
                    end = buffer.find(b"\n")
                    if end < 0:
                        break
                    line, buffer = buffer[:end], buffer[end + 1:]
                    if discarding:
                        discarding = False
                        continue
                    if len(line) + 1 > MAX_LINE_BYTES:
                        self._count(lines=1, errors=1)
                        out.append(b"ERR line too long\n")
                        continue
                    out.append(self._reply(line.rstrip(b"\r")))
                if len(buffer) >= MAX_LINE_BYTES:
                    if not discarding:
                        self._count(lines=1, errors=1)
                        out.append(b"ERR line too long\n")
                    discarding = True
                    buffer = b""
                if out:
                    try:
                        conn.sendall(b"".join(out))
                    except OSError:
                        return
        finally:
            with self._clients_lock:
                self._clients.discard(conn)
                self._active.pop(conn, None)
            conn.close()

    def close(self) -> None:
        """Stop serving, close every connection and join the threads; safe to call twice."""
        if self._closed:
            return
        self._closed = True
        self._stop.set()
        for th in list(self._threads):
            th.join(timeout=2.0)
        self._listener.close()
        with self._clients_lock:
            clients = list(self._clients)
        for conn in clients:
            conn.close()

    def __enter__(self) -> "StageServer":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
