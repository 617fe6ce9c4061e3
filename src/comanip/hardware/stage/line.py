"""The line protocol: a client (:class:`LineStageDriver`) and what a server answers.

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

Public pieces: :class:`LineStageDriver` (a client over pyserial, so it runs on
``socket://host:port`` or a real serial port) and :func:`answer_line` (the reply to one
request, for :class:`comanip.hardware.stage.server.StageServer`).
"""

from __future__ import annotations

import math
import re
import threading
import time
from typing import Any

import numpy as np

from comanip.hardware.stage.base import (
    Stage,
    StageError,
    StageProtocolError,
    StageTimeout,
    TravelLimitError,
    as_travel,
    as_vector,
    check_travel,
    one_line,
)

__all__ = ["MAX_LINE_BYTES", "MOVW_TIMEOUT_S", "LineStageDriver", "answer_line", "parse_numbers"]

MAX_LINE_BYTES = 256

_NUMBER = re.compile(r"[+-]?(?:\d+(?:\.\d*)?|\.\d+)(?:[eE][+-]?\d+)?")


def _fmt(x: float) -> str:
    return repr(float(x))


# --------------------------------------------------------------------------- the protocol

def parse_numbers(words: list[str], n: int, what: str) -> np.ndarray:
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


def answer_line(stage: Stage, line: str) -> tuple[str, bool]:
    """The reply to one request line, and whether it was a move request."""
    words = line.split()
    if not words:
        return "ERR syntax empty line", False
    cmd, args = words[0], words[1:]
    if cmd in ("MOVR", "MOVA", "MOVW"):
        try:
            vector = parse_numbers(args, 3, cmd)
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
            return f"ERR travel {one_line(e)}", True
        except ValueError as e:
            return f"ERR syntax {one_line(e)}", True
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
                raise ImportError("LineStageDriver needs pyserial: install the extra 'hardware' "
                                  "(pip install -e '.[hardware]' in a checkout)") from None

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
                raise StageError(f"stage at {self._url}: {one_line(e)}") from e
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
            return parse_numbers(words, n, keyword)
        except ValueError as e:
            raise StageProtocolError(f"reply to {request!r}: {e}") from None

    def _read_limits(self) -> np.ndarray:
        values = self._numbers("LIM?", "LIM", 6)
        try:
            return as_travel(values.reshape(3, 2))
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
        delta = as_vector("delta_um", delta_um)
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
