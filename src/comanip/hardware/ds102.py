"""Suruga Seiki DS102 / DS112 stage controllers: a :class:`~comanip.hardware.stage.Stage` on pyserial.

The dialect, as the maker's public sample programs and a third-party driver show it (no manual
was at hand; what is unsure is a setting here, :class:`DS102Settings`): ASCII lines ending in
CR; only queries (``...?``) answer, with one line; axis commands are ``AXIn:...`` with
n = 1..6 (X Y Z U V W).

=======================  =============================================  ====================
request                  meaning                                        reply
=======================  =============================================  ====================
``*IDN?``                identity                                       ``SURUGA,DS102...``
``CONTA?``               number of axes (2, 4 or 6)                     an integer
``AXIn:UNIT u``          position unit: 0 pulse, 1 um                   none
``AXIn:GOABS p``         absolute move to p (in the axis' unit)         none
``AXIn:POS?``            position (in the axis' unit)                   a number
``AXIn:SB1?``            status 1: 0x40 moving, 0x02/0x04 a limit       an integer
``AXIn:SB2?``            status 2: 0x01/0x02 CW/CCW limit, 0x04/0x08    an integer
                         CW/CCW soft limit (0x03: no stage connected)
``AXIn:SB3?``            status 3: 0x01 the axis is usable              an integer
``STOP 0`` / ``STOP 1``  emergency / decelerating stop, all axes        none
=======================  =============================================  ====================

Nothing acknowledges a move, so :class:`DS102Stage` never assumes one was taken: after
``GOABS`` it polls ``SB1?`` until the moving bit clears (within a timeout), checks
``SB2?`` (and ``SB1?``'s limit bits) for limit switches, and reads ``POS?`` back. Every reply
is read to its CR within ``timeout_s`` and must be exactly the number expected (an integer
for status and pulses, a decimal number for um): anything else is a
:class:`~comanip.hardware.stage.StageProtocolError`, silence a
:class:`~comanip.hardware.stage.StageTimeout`, an active limit switch a
:class:`~comanip.hardware.stage.StageLimitError`. Each of these sends ``STOP`` first and
latches the driver: every later move is refused (``stop`` still works) until a new driver
connects. Travel limits (um, the wire's frame) are checked before anything is sent.

Frames: each of the wire frame's x, y, z is one controller axis with a sign
(:attr:`DS102Settings.axes`, ``(1, 2, 3)`` by default; ``(2, -1, 3)`` drives x with axis 2,
y with axis 1 reversed). Units: with ``unit="um"`` (the default) the driver sets ``UNIT 1``
and the controller converts (its ``RESOLUT?`` must be right); with ``unit="pulse"`` it sets
``UNIT 0`` and converts itself with ``pulses_per_um``.
"""

from __future__ import annotations

import dataclasses
import math
import re
import threading
import time
from typing import Any

import numpy as np

from comanip.hardware.stage.base import (
    AXES,
    DEFAULT_TRAVEL_UM,
    StageError,
    StageLimitError,
    StageProtocolError,
    StageTimeout,
    TravelLimitError,
    as_travel,
    as_vector,
    check_timeout,
    check_travel,
    one_line,
)

__all__ = [
    "EOLS",
    "UNITS",
    "SB1_MOVING",
    "SB1_LIMITS",
    "SB2_LIMITS",
    "SB2_NO_STAGE",
    "SB3_READY",
    "DS102Settings",
    "DS102Stage",
    "parse_axes",
    "axes_option",
    "limit_text",
    "add_arguments",
    "settings_from_args",
]

#: Line endings a controller may expect (CR is the documented one).
EOLS = {"cr": b"\r", "crlf": b"\r\n", "lf": b"\n"}
#: Position units the driver can set, and their ``UNIT`` codes.
UNITS = {"pulse": 0, "um": 1}
SB1_MOVING = 0x40
SB1_LIMITS = 0x02 | 0x04
SB2_CW_LIMIT, SB2_CCW_LIMIT, SB2_CW_SOFT, SB2_CCW_SOFT = 0x01, 0x02, 0x04, 0x08
SB2_LIMITS = 0x0F
SB2_NO_STAGE = SB2_CW_LIMIT | SB2_CCW_LIMIT
SB3_READY = 0x01
MAX_REPLY_BYTES = 64

_INTEGER = re.compile(r"[+-]?\d{1,12}")
_DECIMAL = re.compile(r"[+-]?(?:\d{1,12}(?:\.\d{0,9})?|\.\d{1,9})")


def parse_axes(axes: Any) -> tuple[int, int, int]:
    """The axis map as three signed controller axes (x, y, z -> +-1..6, each axis once):
    ``(1, 2, 3)``, ``"2,-1,3"`` or ``["2", "-1", "3"]``. One-line ValueError otherwise."""
    items = axes.replace(",", " ").split() if isinstance(axes, str) else list(axes)
    try:
        values = tuple(int(str(a).strip()) for a in items)
    except ValueError:
        raise ValueError(f"axes: expected three signed controller axes (+-1..6), got {axes!r}") from None
    if len(values) != 3 or any(not 1 <= abs(a) <= 6 for a in values):
        raise ValueError(f"axes: expected three signed controller axes (+-1..6), got {axes!r}")
    if len({abs(a) for a in values}) != 3:
        raise ValueError(f"axes: each controller axis at most once, got {axes!r}")
    return values  # type: ignore[return-value]


def limit_text(sb2: int) -> str:
    """The limit switches ``SB2?`` reports, in words (``"CW limit, CCW soft limit"``)."""
    names = [(SB2_CW_LIMIT, "CW limit"), (SB2_CCW_LIMIT, "CCW limit"), (SB2_CW_SOFT, "CW soft limit"),
             (SB2_CCW_SOFT, "CCW soft limit")]
    return ", ".join(n for bit, n in names if sb2 & bit) or "none"


@dataclasses.dataclass(frozen=True)
class DS102Settings:
    """How a DS102/DS112 is wired and spoken to; each field unsure on a real controller is here.

    - ``axes``: the controller axis (1..6) of the wire frame's x, y and z, negative for a
      reversed one (see :func:`parse_axes`);
    - ``unit``: ``"um"`` (``UNIT 1``: the controller converts) or ``"pulse"`` (``UNIT 0``:
      positions in pulses, converted with ``pulses_per_um``, pulses per um, required then);
    - ``set_unit``: send ``AXIn:UNIT`` on connecting (False: keep the controller's own; it
      must then match ``unit``);
    - ``decimals``: digits after the point of a target in um (``unit="um"``);
    - ``eol``: the line ending, ``"cr"`` (documented), ``"crlf"`` or ``"lf"``;
    - ``identity``: a text ``*IDN?``'s reply must contain (case-insensitive; ``""``: any reply);
    - ``check_ready``: ask ``SB3?`` on connecting and refuse an axis that is not usable;
    - ``poll_s``: pause (s) between two status polls while a move runs (0: back to back;
      the maker's sample waits 100 ms between a query and its read, faster is unsure);
    - ``stop_mode``: ``0`` emergency stop (``STOP 0``, the default), ``1`` decelerating stop;
    - ``pipeline``: send a move's status and position queries in one write and read the replies
      after (one round trip a move instead of up to nine); a controller must then take queued
      lines in order, which is unsure on a real DS102 (check it before relying on it).
    """

    axes: tuple[int, int, int] = (1, 2, 3)
    unit: str = "um"
    pulses_per_um: float | None = None
    set_unit: bool = True
    decimals: int = 3
    eol: str = "cr"
    identity: str = "SURUGA"
    check_ready: bool = True
    poll_s: float = 0.0
    stop_mode: int = 0
    pipeline: bool = False

    def __post_init__(self):
        object.__setattr__(self, "axes", parse_axes(self.axes))
        if self.unit not in UNITS:
            raise ValueError(f"unit: expected one of {', '.join(UNITS)}, got {self.unit!r}")
        if self.unit == "pulse":
            ppu = self.pulses_per_um
            if ppu is None or not (isinstance(ppu, (int, float)) and math.isfinite(ppu) and ppu > 0):
                raise ValueError(f"pulses_per_um: expected a positive number (pulses per um) with unit "
                                 f"'pulse', got {ppu!r}")
        if self.eol not in EOLS:
            raise ValueError(f"eol: expected one of {', '.join(EOLS)}, got {self.eol!r}")
        if not (isinstance(self.decimals, int) and 0 <= self.decimals <= 6):
            raise ValueError(f"decimals: expected an integer in [0, 6], got {self.decimals!r}")
        if self.stop_mode not in (0, 1):
            raise ValueError(f"stop_mode: expected 0 (emergency) or 1 (decelerating), got {self.stop_mode!r}")
        check_timeout("poll_s", self.poll_s)

    @property
    def scale(self) -> float:
        """Controller units per um: ``pulses_per_um`` in pulses, 1 in um."""
        return float(self.pulses_per_um) if self.unit == "pulse" else 1.0

    def to_controller(self, frame_um: np.ndarray) -> list[str]:
        """The (3,) frame position (um) as the three ``GOABS`` arguments, in x, y, z order."""
        out = []
        for x, axis in zip(frame_um, self.axes):
            value = math.copysign(1.0, axis) * float(x) * self.scale
            if self.unit == "pulse":
                out.append(str(int(round(value))))
            else:
                text = f"{value:.{self.decimals}f}"
                if "." in text:
                    text = text.rstrip("0").rstrip(".")
                out.append("0" if text in ("-0", "") else text)
        return out

    def to_frame(self, values: list[float]) -> np.ndarray:
        """Three controller positions (x, y, z's axes, in the controller's unit) as the (3,) frame position (um)."""
        return np.array([math.copysign(1.0, a) * v / self.scale for v, a in zip(values, self.axes)])


class DS102Stage:
    """A :class:`~comanip.hardware.stage.Stage` behind a Suruga Seiki DS102/DS112 controller.

    ``url``: anything ``serial.serial_for_url`` opens (``/dev/ttyUSB0``, ``socket://host:port``
    for :class:`comanip.hardware.ds102_sim.DS102Server`); ``port``: an open serial-like object
    instead (``write``, ``read_until``, ``reset_input_buffer``, ``close``). ``travel_um``: (3, 2)
    travel per frame axis (um), checked before any move is sent (the controller reports none).
    ``settings``: :class:`DS102Settings`. ``timeout_s`` (s) bounds each reply; ``baudrate``
    applies to a real serial port (9600 is common).

    Connecting asks ``*IDN?`` (its reply must contain ``settings.identity``), ``CONTA?`` (the
    mapped axes must exist), sets the unit, and checks each mapped axis: ``SB2?`` (0x03: no
    stage; any other limit bit: the stage rests on a limit switch), ``SB3?`` (usable) and
    ``POS?`` (inside ``travel_um``). Any failure there raises and nothing moves. Safe to share
    between threads: one exchange at a time.
    """

    def __init__(self, url: str | None = None, travel_um=DEFAULT_TRAVEL_UM, settings: DS102Settings | None = None,
                 *, timeout_s: float = 0.5, baudrate: int = 9600, port: Any = None):
        self.settings = settings if settings is not None else DS102Settings()
        self.timeout_s = check_timeout("timeout_s", timeout_s, allow_zero=False)
        self._travel = as_travel(travel_um)
        self._eol = EOLS[self.settings.eol]
        if (url is None) == (port is None):
            raise ValueError("DS102Stage: give exactly one of url or port")
        if port is None:
            try:
                import serial  # pyserial: the 'hardware' extra
            except ImportError:
                raise ImportError("DS102Stage needs pyserial: pip install -e '.[hardware]'") from None
            port = serial.serial_for_url(url, baudrate=baudrate, timeout=self.timeout_s,
                                         write_timeout=self.timeout_s)
        elif hasattr(port, "timeout"):
            port.timeout = self.timeout_s          # each reply waits timeout_s at most
        self._port = port
        self._url = url if url is not None else repr(port)
        self._lock = threading.RLock()
        self._closed = False
        self._fault = ""          # why the driver stopped the stage; moves are refused once set
        self._outbox = b""        # commands waiting to go out with the next query
        self._sent: list[str | None] = [None, None, None]   # the GOABS argument last sent per frame axis
        #: The frame axes (indices 0-2) in the order their ``GOABS`` go out, as the controller
        #: then runs them one after another (None: x, y, z). ``comanip agent`` sets it before each
        #: move to :func:`~comanip.hardware.stage.shortening_first` of its step and its reading.
        self.axis_order: list[int] | None = None
        self._pending: set[int] = set()       # controller axes sent a GOABS since the last wait
        self.stop_count = 0
        try:
            self._connect()
        except BaseException:
            self.close()
            raise

    # -- one exchange

    def _send(self, data: bytes) -> None:
        if self._closed:
            raise StageError("DS102Stage is closed")
        try:
            self._port.write(data)
        except Exception as e:
            raise StageError(f"DS102 at {self._url}: {one_line(e)}") from e

    def _queue(self, command: str) -> None:
        """Hold a command (it has no reply) to go out with the next query or :meth:`_flush`:
        one write a round trip (over TCP, a write that no reply follows would hold the next one
        back for the peer's delayed acknowledgement, tens of ms)."""
        self._outbox += command.encode("ascii") + self._eol

    def _flush(self) -> None:
        if self._outbox:
            data, self._outbox = self._outbox, b""
            self._send(data)

    def _write(self, command: str) -> None:
        self._queue(command)
        self._flush()

    def _read_reply(self, request: str) -> str:
        """One reply line (without its line ending) to ``request``, read to CR within the timeout."""
        try:
            raw = self._port.read_until(self._eol[-1:], MAX_REPLY_BYTES)
        except Exception as e:
            raise StageError(f"DS102 at {self._url}: {one_line(e)}") from e
        if not raw.endswith(self._eol[-1:]):
            if len(raw) >= MAX_REPLY_BYTES:
                raise StageProtocolError(f"DS102 reply to {request!r} longer than {MAX_REPLY_BYTES} bytes: {raw[:40]!r}")
            what = f"only {raw[:40]!r}" if raw else "nothing"
            raise StageTimeout(f"DS102 at {self._url}: no reply to {request!r} within {self.timeout_s:g} s ({what})")
        try:
            text = raw.decode("ascii")
        except UnicodeDecodeError:
            raise StageProtocolError(f"DS102 reply to {request!r} is not ASCII: {raw[:40]!r}") from None
        text = text.strip("\r\n")
        if not text.isprintable():
            raise StageProtocolError(f"DS102 reply to {request!r} has control characters: {raw[:40]!r}")
        return text.strip()

    def _ask(self, requests: list[str]) -> list[str]:
        """The replies to ``requests`` (queries), in order. One query, one write and one reply at
        a time; with :attr:`DS102Settings.pipeline`, every query in one write and then every
        reply, each within the timeout: a reply missing anywhere makes the last read time out,
        and nothing of the batch is used. Held commands go out in the first write."""
        with self._lock:
            try:
                self._port.reset_input_buffer()   # a late reply to an earlier query is stale
            except Exception as e:
                raise StageError(f"DS102 at {self._url}: {one_line(e)}") from e
            groups = [requests] if self.settings.pipeline else [[r] for r in requests]
            replies = []
            for group in groups:
                data, self._outbox = self._outbox + b"".join(r.encode("ascii") + self._eol for r in group), b""
                self._send(data)
                replies += [self._read_reply(r) for r in group]
            return replies

    def _query(self, request: str) -> str:
        """Send a query, return its reply line (without the line ending)."""
        return self._ask([request])[0]

    @staticmethod
    def _as_integer(request: str, reply: str, low: int | None = None, high: int | None = None) -> int:
        if not _INTEGER.fullmatch(reply):
            raise StageProtocolError(f"DS102 reply to {request!r} should be an integer, got {reply[:40]!r}")
        value = int(reply)
        if (low is not None and value < low) or (high is not None and value > high):
            raise StageProtocolError(f"DS102 reply to {request!r} should be in [{low}, {high}], got {value}")
        return value

    def _as_number(self, request: str, reply: str) -> float:
        pattern = _INTEGER if self.settings.unit == "pulse" else _DECIMAL
        if not pattern.fullmatch(reply):
            kind = "an integer (pulses)" if self.settings.unit == "pulse" else "a number (um)"
            raise StageProtocolError(f"DS102 reply to {request!r} should be {kind}, got {reply[:40]!r}")
        return float(reply)

    def _integer(self, request: str, low: int | None = None, high: int | None = None) -> int:
        return self._as_integer(request, self._query(request), low, high)

    def _failed(self, error: StageError) -> StageError:
        """Stop the stage (best effort), latch the driver and hand back ``error`` to raise."""
        self._outbox = b""         # a move not sent yet never goes out
        if not self._fault:
            self._fault = one_line(error)
        try:
            self.stop()
        except StageError:
            pass
        return error

    def _guarded(self, fn, *args):
        """``fn(*args)``; any stage error on the way stops the stage and latches the driver."""
        try:
            return fn(*args)
        except StageError as e:
            raise self._failed(e) from None

    # -- connecting

    def _connect(self) -> None:
        s = self.settings
        with self._lock:
            idn = self._query("*IDN?")
            if s.identity and s.identity.lower() not in idn.lower():
                raise StageProtocolError(f"{self._url} is not a DS102/DS112: '*IDN?' answered {idn[:60]!r} "
                                         f"(expected it to contain {s.identity!r})")
            n_axes = self._integer("CONTA?", 1, 6)
            for axis in s.axes:
                if abs(axis) > n_axes:
                    raise StageError(f"DS102 at {self._url} has {n_axes} axes; the axis map uses axis {abs(axis)}")
            if s.set_unit:
                for axis in s.axes:
                    self._queue(f"AXI{abs(axis)}:UNIT {UNITS[s.unit]}")
            for name, axis in zip(AXES, s.axes):
                n = abs(axis)
                sb2 = self._integer(f"AXI{n}:SB2?", 0, 0xFFFF)
                if sb2 & SB2_NO_STAGE == SB2_NO_STAGE:
                    raise StageError(f"DS102 axis {n} (frame {name}): no stage connected (SB2? = {sb2:#04x})")
                if sb2 & SB2_LIMITS:
                    raise StageLimitError(f"DS102 axis {n} (frame {name}) rests on a limit switch: "
                                          f"{limit_text(sb2)} (SB2? = {sb2:#04x})")
                if s.check_ready:
                    sb3 = self._integer(f"AXI{n}:SB3?", 0, 0xFFFF)
                    if not sb3 & SB3_READY:
                        raise StageError(f"DS102 axis {n} (frame {name}) is not usable (SB3? = {sb3:#04x})")
            position = self._read_position()
            try:
                check_travel(position, self._travel)
            except TravelLimitError as e:
                raise TravelLimitError(f"the stage starts outside its travel: {e}") from None
            self._sent = s.to_controller(position)      # an axis already there gets no GOABS

    # -- reading

    def _position_requests(self) -> list[str]:
        return [f"AXI{abs(axis)}:POS?" for axis in self.settings.axes]

    def _position_of(self, requests: list[str], replies: list[str]) -> np.ndarray:
        return self.settings.to_frame([self._as_number(q, r) for q, r in zip(requests, replies)])

    def _read_position(self) -> np.ndarray:
        requests = self._position_requests()
        return self._position_of(requests, self._ask(requests))

    @staticmethod
    def _moving(requests: list[str], replies: list[str]) -> bool:
        """Whether a ``SB1?`` reply has the moving bit; :class:`StageLimitError` on a limit bit."""
        moving = False
        for q, r in zip(requests, replies):
            sb1 = DS102Stage._as_integer(q, r, 0, 0xFFFF)
            if sb1 & SB1_LIMITS:
                raise StageLimitError(f"DS102 axis {q[3]} reached a mechanical limit (SB1? = {sb1:#04x})")
            moving |= bool(sb1 & SB1_MOVING)
        return moving

    @staticmethod
    def _check_limits(requests: list[str], replies: list[str]) -> None:
        for q, r in zip(requests, replies):
            sb2 = DS102Stage._as_integer(q, r, 0, 0xFFFF)
            if sb2 & SB2_LIMITS:
                raise StageLimitError(f"DS102 axis {q[3]}: {limit_text(sb2)} (SB2? = {sb2:#04x})")

    def _settle(self, axes: list[int], timeout_s: float) -> np.ndarray:
        """Poll ``SB1?`` of ``axes`` until none moves (:class:`StageTimeout` after ``timeout_s``),
        check their ``SB2?``, and read the position back (um). Pipelined, the first batch asks
        everything at once: a move that is over by then costs one round trip."""
        deadline = time.monotonic() + timeout_s
        sb1 = [f"AXI{n}:SB1?" for n in axes]
        tail = [f"AXI{n}:SB2?" for n in axes] + self._position_requests()
        ahead = tail if self.settings.pipeline else []
        replies = self._ask(sb1 + ahead)
        while self._moving(sb1, replies[:len(sb1)]):
            if time.monotonic() >= deadline:
                raise StageTimeout(f"DS102 axis {axes[0]} still moving after {timeout_s:g} s"
                                   if len(axes) == 1 else f"DS102 axes {axes} still moving after {timeout_s:g} s")
            if self.settings.poll_s:
                time.sleep(self.settings.poll_s)
            replies = self._ask(sb1 + ahead)
        rest = replies[len(sb1):] if ahead else self._ask(tail)
        self._check_limits(tail[:len(axes)], rest[:len(axes)])
        return self._position_of(tail[len(axes):], rest[len(axes):])

    def _refuse_if_faulted(self) -> None:
        if self._fault:
            raise StageError(f"DS102 at {self._url} was stopped after an error ({self._fault}); reconnect to move")

    # -- the Stage protocol

    @property
    def travel_um(self) -> np.ndarray:
        """(3, 2) travel range (um, frame axes), a copy."""
        return self._travel.copy()

    def get_position(self) -> np.ndarray:
        """The (3,) position (um, frame axes) from each axis' ``POS?``."""
        with self._lock:
            return self._guarded(self._read_position)

    def move_to(self, target_um, *, send: bool = True) -> None:
        """``GOABS`` each frame axis whose target changed (um, checked against the travel first).
        Nothing is acknowledged: :meth:`wait_move` tells when (and whether) the move ended.
        ``send=False`` holds the commands for the next query (:meth:`move_to_and_wait`)."""
        target = check_travel(target_um, self._travel)
        with self._lock:
            self._refuse_if_faulted()
            args = self.settings.to_controller(target)
            order = self.axis_order if self.axis_order is not None else (0, 1, 2)
            for i in order:
                axis, arg = self.settings.axes[i], args[i]
                if arg != self._sent[i]:
                    self._queue(f"AXI{abs(axis)}:GOABS {arg}")
                    self._sent[i] = arg
                    self._pending.add(abs(axis))
            if send:
                self._guarded(self._flush)

    def move_by(self, delta_um) -> None:
        """Move by ``delta_um`` (3,) (um) from the position ``POS?`` reports; the target is checked first."""
        delta = as_vector("delta_um", delta_um)
        self.move_to(self.get_position() + delta)

    def is_moving(self) -> bool:
        """True while a mapped axis' ``SB1?`` has the moving bit (0x40)."""
        with self._lock:
            requests = [f"AXI{abs(a)}:SB1?" for a in self.settings.axes]
            return self._guarded(lambda: self._moving(requests, self._ask(requests)))

    def _wait_axes(self) -> list[int]:
        axes = sorted(self._pending) or [abs(a) for a in self.settings.axes]
        self._pending = set()
        return axes

    def wait_move(self, timeout_s: float) -> None:
        """Poll ``SB1?`` until no axis moves, then check ``SB2?`` for limit switches: the axes
        sent a move since the last wait (every mapped axis when there are none).
        :class:`StageTimeout` after ``timeout_s`` (s), :class:`StageLimitError` on a limit; both
        stop the stage first."""
        timeout = check_timeout("timeout_s", timeout_s)
        with self._lock:
            self._guarded(self._settle, self._wait_axes(), timeout)

    def move_to_and_wait(self, target_um, timeout_s: float | None = None) -> np.ndarray:
        """Move to ``target_um`` (3,) (um), wait until it ended (``timeout_s``, s; default the
        driver's ``timeout_s``) and return the (3,) position (um) read back. The moves go out
        with the first status query, in one write."""
        timeout = check_timeout("timeout_s", self.timeout_s if timeout_s is None else timeout_s)
        with self._lock:
            self.move_to(target_um, send=False)
            position = self._guarded(self._settle, self._wait_axes(), timeout)
            # the next move's "changed" test compares with what the controller reports
            self._sent = self.settings.to_controller(position)
        return position

    def stop(self) -> None:
        """``STOP 0`` (or ``STOP 1``, :attr:`DS102Settings.stop_mode`): stop all axes. Nothing answers it."""
        with self._lock:
            self._sent = [None, None, None]
            self._outbox = b""
            self._write(f"STOP {self.settings.stop_mode}")
            self.stop_count += 1

    @property
    def fault(self) -> str:
        """Why the driver stopped the stage and refuses moves (``""``: it has not)."""
        return self._fault

    def close(self) -> None:
        """Close the port; safe to call twice."""
        if self._closed:
            return
        self._closed = True
        try:
            self._port.close()
        except Exception:
            pass

    def __enter__(self) -> "DS102Stage":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"DS102Stage({self._url!r}, axes={self.settings.axes}, unit={self.settings.unit!r})"


# --------------------------------------------------------------------------- options

def add_arguments(p) -> None:
    """The DS102 driver's options (``comanip agent --stage-protocol ds102``)."""
    g = p.add_argument_group("DS102/DS112 stage controller (--stage-protocol ds102)")
    g.add_argument("--ds102-axes", nargs=3, default=["1", "2", "3"], metavar=("X", "Y", "Z"),
                   help="the controller axis (1-6) of the wire frame's x, y, z; negative reverses it "
                        "(default: 1 2 3)")
    g.add_argument("--ds102-unit", choices=tuple(UNITS), default="um",
                   help="position unit set on the controller: um (UNIT 1, the controller converts; the "
                        "default) or pulse (UNIT 0, converted with --ds102-pulses-per-um)")
    g.add_argument("--ds102-pulses-per-um", type=float, default=None,
                   help="pulses per um of each axis (required with --ds102-unit pulse; see RESOLUT?)")
    g.add_argument("--ds102-keep-unit", action="store_true",
                   help="do not send AXIn:UNIT on connecting (the controller's must match --ds102-unit)")
    g.add_argument("--ds102-eol", choices=tuple(EOLS), default="cr", help="line ending (default: %(default)s)")
    g.add_argument("--ds102-poll", type=float, default=0.0,
                   help="seconds between status polls while a move runs (default: %(default)s)")
    g.add_argument("--ds102-stop", type=int, choices=(0, 1), default=0,
                   help="STOP 0 (emergency, the default) or STOP 1 (decelerating)")
    g.add_argument("--ds102-pipeline", action="store_true",
                   help="send a move's status and position queries in one write and read the replies after "
                        "(one round trip a move; the controller must take queued lines in order)")
    g.add_argument("--ds102-no-ready-check", action="store_true",
                   help="do not ask SB3? on connecting (a controller without it)")


def axes_option(values) -> tuple[int, int, int]:
    """``--ds102-axes``' three values as :func:`parse_axes` reads them; a one-line ConfigError."""
    from comanip.config import ConfigError
    try:
        return parse_axes(values)
    except ValueError as e:
        raise ConfigError(f"--ds102-axes: {str(e).removeprefix('axes: ')}") from None


def settings_from_args(args) -> DS102Settings:
    """:class:`DS102Settings` from :func:`add_arguments`' options; one-line ConfigError naming the flag."""
    from comanip.config import ConfigError
    axes = axes_option(args.ds102_axes)
    if args.ds102_unit == "pulse" and args.ds102_pulses_per_um is None:
        raise ConfigError("--ds102-pulses-per-um: required with --ds102-unit pulse (pulses per um; see RESOLUT?)")
    from comanip.hardware import options
    options.number("--ds102-pulses-per-um", args.ds102_pulses_per_um, 0, 1e9, low_open=True, unit="pulses/um")
    options.number("--ds102-poll", args.ds102_poll, 0, 10, unit="s")
    return DS102Settings(axes=axes, unit=args.ds102_unit, pulses_per_um=args.ds102_pulses_per_um,
                         set_unit=not args.ds102_keep_unit, eol=args.ds102_eol, poll_s=args.ds102_poll,
                         stop_mode=args.ds102_stop, check_ready=not args.ds102_no_ready_check,
                         pipeline=args.ds102_pipeline)
