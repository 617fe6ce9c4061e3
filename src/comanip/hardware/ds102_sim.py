"""A simulated Suruga Seiki DS102 controller in front of a stage, served over TCP.

:class:`DS102Controller` answers the dialect of :mod:`comanip.hardware.ds102` for a
:class:`~comanip.hardware.stage.Stage` (um, the wire's frame) wired to its axes through an
axis map with signs, as a real controller is wired to its motors; :class:`DS102Server` serves
it on a TCP port (``socket://host:port`` for pyserial, so that
:class:`~comanip.hardware.ds102.DS102Stage` talks to it as to a serial port), and
``comanip bench --stage-protocol ds102`` serves one per arm in front of the bench's stages.

What it does, as a controller does: only queries answer (one line ending in CR); lines it
cannot parse, and unknown commands, are ignored (no reply; counted in ``ignored``); ``UNIT``
switches an axis between pulses (``pulses_per_um``) and um; ``GOABS`` and ``PULS n:GO CW`` /
``GO CCW`` move the stage at once, but a target beyond a limit switch (``switches_um``, by
default the stage's travel) stops the axis at the switch and latches that switch in ``SB1?``
and ``SB2?`` until the axis moves back; ``moving_polls`` makes ``SB1?`` report the moving bit
for that many polls after each move (a move that takes time, without a clock). Controller
axes beyond the map answer ``SB2? 3`` (no stage). ``reply_filter(request, reply)`` lets a test
rewrite, hold back or drop any reply (:mod:`tests.hardware.test_ds102`'s fuzzed controller).
"""

from __future__ import annotations

import math
import re
import threading
from typing import Callable

from comanip.hardware.ds102 import (
    SB1_MOVING,
    SB2_CCW_LIMIT,
    SB2_CW_LIMIT,
    SB2_NO_STAGE,
    SB3_READY,
    UNITS,
    axes_option,
    parse_axes,
)
from comanip.hardware.stage.base import Stage, as_travel
from comanip.hardware.stage.server import LineServer

__all__ = ["IDENTITY", "DS102Controller", "DS102Server", "add_arguments", "server_options"]

IDENTITY = "SURUGA,DS102,comanip-simulated,1.0"

_NUMBER = re.compile(r"[+-]?(?:\d{1,12}(?:\.\d{0,9})?|\.\d{1,9})")
_AXIS = re.compile(r"AXI([1-6])")


class DS102Controller:
    """The DS102 dialect for one stage: :meth:`answer` takes a request line, gives the reply.

    ``stage``: a :class:`Stage` (um, frame axes); ``axes``: the signed controller axis of
    each frame axis (:func:`~comanip.hardware.ds102.parse_axes`); ``pulses_per_um``: the
    pulse scale (default: one pulse a step of ``resolution_um``, else 20); ``n_axes``: what
    ``CONTA?`` answers (2, 4 or 6); ``switches_um``: (3, 2) limit switch positions per frame
    axis (um; default the stage's travel); ``unit``: each axis' unit at power-on (``"pulse"``);
    ``moving_polls``: ``SB1?`` polls that report moving after each move. Counters:
    ``lines``, ``move_requests``, ``moves`` (axis moves carried out), ``stops`` (and
    ``stop_modes``), ``ignored`` (lines not understood: no reply), ``queries``.
    """

    def __init__(self, stage: Stage, axes=(1, 2, 3), pulses_per_um: float | None = None, *, n_axes: int = 4,
                 switches_um=None, unit: str = "pulse", moving_polls: int = 0, decimals: int = 3):
        self.stage = stage
        self.axes = parse_axes(axes)
        if pulses_per_um is None:
            res = getattr(stage, "resolution_um", None)
            pulses_per_um = 1.0 / res if res else 20.0
        self.pulses_per_um = float(pulses_per_um)
        if not (math.isfinite(self.pulses_per_um) and self.pulses_per_um > 0):
            raise ValueError(f"pulses_per_um: expected a positive number, got {pulses_per_um!r}")
        if n_axes not in (2, 4, 6) or n_axes < max(abs(a) for a in self.axes):
            raise ValueError(f"n_axes: expected 2, 4 or 6 and at least the mapped axes, got {n_axes!r}")
        self.n_axes = n_axes
        self.switches_um = as_travel(stage.travel_um if switches_um is None else switches_um)
        if unit not in UNITS:
            raise ValueError(f"unit: expected one of {', '.join(UNITS)}, got {unit!r}")
        self.unit = {n: UNITS[unit] for n in range(1, 7)}
        self.moving_polls = int(moving_polls)
        self.decimals = int(decimals)
        self._frame = {abs(a): (i, 1.0 if a > 0 else -1.0) for i, a in enumerate(self.axes)}
        self._latched = {n: 0 for n in range(1, 7)}     # SB2 limit bits latched per controller axis
        self._moving = {n: 0 for n in range(1, 7)}      # SB1 polls still to report moving
        self._pulses = {n: 0 for n in range(1, 7)}      # PULS n set per axis
        self.lines = self.moves = self.move_requests = self.stops = self.ignored = self.queries = 0
        self.stop_modes: list[int] = []

    # -- units

    def _scale(self, n: int) -> float:
        return self.pulses_per_um if self.unit[n] == 0 else 1.0

    def _value(self, n: int) -> str:
        """Axis ``n``'s position in its unit, as the controller prints it."""
        if n not in self._frame:
            return "0"
        i, sign = self._frame[n]
        v = sign * float(self.stage.get_position()[i]) * self._scale(n)
        if self.unit[n] == 0:
            return str(int(round(v)))
        text = f"{v:.{self.decimals}f}"
        return "0" if float(text) == 0 else text

    # -- motion

    def _go(self, n: int, value: float) -> None:
        """Move axis ``n`` to ``value`` (its unit); a target beyond a switch stops at it, latched."""
        if n not in self._frame:
            return
        i, sign = self._frame[n]
        target_um = sign * value / self._scale(n)
        low, high = self.switches_um[i]
        position = self.stage.get_position()
        latched = 0
        if target_um > high:
            target_um, latched = high, (SB2_CW_LIMIT if sign > 0 else SB2_CCW_LIMIT)
        elif target_um < low:
            target_um, latched = low, (SB2_CCW_LIMIT if sign > 0 else SB2_CW_LIMIT)
        if self._latched[n] and not latched:
            # a latched switch clears once the axis moves back off it
            toward = (target_um - position[i]) * sign
            cw_latched = self._latched[n] & SB2_CW_LIMIT
            if (cw_latched and toward >= 0) or (not cw_latched and toward <= 0):
                return        # a move further into the switch: the controller does not move
        new = position.copy()
        new[i] = target_um
        self.stage.move_to(new)
        self._latched[n] = latched
        self._moving[n] = self.moving_polls
        self.moves += 1

    # -- status

    def _sb1(self, n: int) -> int:
        bits = 0
        if self._moving[n] > 0:
            self._moving[n] -= 1
            bits |= SB1_MOVING
        if self._latched[n] & SB2_CW_LIMIT:
            bits |= 0x02
        if self._latched[n] & SB2_CCW_LIMIT:
            bits |= 0x04
        return bits

    def _sb2(self, n: int) -> int:
        if n not in self._frame:
            return SB2_NO_STAGE
        return self._latched[n]

    # -- one line

    def answer(self, line: str) -> str | None:
        """The reply (without CR) to one request line, or None (commands answer nothing)."""
        self.lines += 1
        replies: list[str] = []
        axis = None
        parts = [p.strip() for p in line.strip().split(":")]
        if not parts or not parts[0]:
            self.ignored += 1
            return None
        for part in parts:
            words = part.split()
            if not words:
                self.ignored += 1
                return None
            m = _AXIS.fullmatch(words[0])
            if m and len(words) == 1:
                axis = int(m.group(1))
                continue
            reply = self._part(axis, words)
            if reply is False:
                self.ignored += 1
                return None        # a line it cannot parse is dropped whole, as nothing answers
            if reply is not None:
                replies.append(reply)
        return "\r".join(replies) if replies else None

    def _part(self, axis: int | None, words: list[str]):
        """One command of a line: its reply text, None (no reply) or False (not understood)."""
        cmd, args = words[0].upper(), words[1:]
        if cmd.endswith("?"):
            self.queries += 1
            if args:
                return False
            if cmd == "*IDN?":
                return IDENTITY
            if cmd == "DS102VER?":
                return "1.00"
            if cmd == "CONTA?":
                return str(self.n_axes)
            if axis is None or axis > self.n_axes:
                return False
            if cmd == "POS?":
                return self._value(axis)
            if cmd == "SB1?":
                return str(self._sb1(axis))
            if cmd == "SB2?":
                return str(self._sb2(axis))
            if cmd == "SB3?":
                return str(SB3_READY if axis in self._frame else 0)
            if cmd == "HOME?":
                return "0"
            if cmd == "UNIT?":
                return str(self.unit[axis])
            if cmd == "RESOLUT?":
                return f"{1.0 / self.pulses_per_um:g}"
            return False
        if cmd == "STOP":
            if len(args) != 1 or args[0] not in ("0", "1"):
                return False
            self.stops += 1
            self.stop_modes.append(int(args[0]))
            self._moving = {n: 0 for n in self._moving}
            return None
        if axis is None or axis > self.n_axes:
            return False
        if cmd == "UNIT":
            if len(args) != 1 or args[0] not in ("0", "1"):
                return False      # 2 mm, 3 deg, 4 mrad: not simulated
            self.unit[axis] = int(args[0])
            return None
        if cmd == "GOABS":
            self.move_requests += 1
            if len(args) != 1 or not _NUMBER.fullmatch(args[0]):
                return False
            self._go(axis, float(args[0]))
            return None
        if cmd == "PULS":
            if len(args) != 1 or not re.fullmatch(r"\d{1,12}", args[0]):
                return False
            self._pulses[axis] = int(args[0])
            return None
        if cmd == "GO":
            self.move_requests += 1
            if len(args) != 1 or args[0] not in ("CW", "CCW"):
                return False      # jogs and homing are not simulated
            if axis not in self._frame:
                return None
            current = float(self._value(axis))
            step = self._pulses[axis] if self.unit[axis] == 0 else self._pulses[axis] / self.pulses_per_um
            self._go(axis, current + (step if args[0] == "CW" else -step))
            return None
        if cmd in ("SELSP", "L0", "R0", "S0", "F0"):
            return None if len(args) == 1 and _NUMBER.fullmatch(args[0]) else False
        return False


class DS102Server(LineServer):
    """A :class:`DS102Controller` over TCP (lines end with CR; a LF around them is ignored).

    ``stage`` and ``controller_options`` make the controller (or pass ``controller``);
    ``reply_filter(request, reply) -> bytes | None``, if given, sees every reply (bytes with
    its CR, or None for a command) before it is sent and returns what is sent instead (None:
    nothing). The rest as :class:`~comanip.hardware.stage.server.LineServer`: a refused or
    idle connection is closed without a word, as a serial line says nothing.
    """

    terminator = b"\r"
    thread_name = "DS102Server"

    def __init__(self, stage: Stage | None = None, host: str = "127.0.0.1", port: int = 0, *,
                 controller: DS102Controller | None = None,
                 reply_filter: Callable[[str, bytes | None], bytes | None] | None = None,
                 max_clients: int = 4, idle_timeout_s: float = 60.0, evict_idle_s: float = 1.0,
                 **controller_options):
        if controller is None:
            if stage is None:
                raise ValueError("DS102Server: give a stage or a controller")
            controller = DS102Controller(stage, **controller_options)
        self.controller = controller
        self.reply_filter = reply_filter
        self.filter_lock = threading.Lock()
        super().__init__(controller.stage, host, port, max_clients=max_clients, idle_timeout_s=idle_timeout_s,
                         evict_idle_s=evict_idle_s)

    def answer(self, line: bytes) -> bytes | None:
        self.count(lines=1)
        try:
            text = line.decode("ascii").strip("\r\n \t")
        except UnicodeDecodeError:
            text = None
        reply = None
        if text is None or not text.isprintable():
            self.controller.ignored += 1
            self.count(errors=1)
        else:
            c = self.controller
            moves, requests = c.moves, c.move_requests
            try:
                out = c.answer(text)
            except Exception:       # the stage failed: a controller would say nothing
                c.ignored += 1
                self.count(errors=1)
                out = None
            self.count(moves=c.moves - moves, move_requests=c.move_requests - requests)
            reply = (out + "\r").encode("ascii") if out is not None else None
        if self.reply_filter is not None:
            with self.filter_lock:
                reply = self.reply_filter(text if text is not None else repr(line), reply)
        return reply


# --------------------------------------------------------------------------- bench options

def add_arguments(p) -> None:
    """The simulated controller's wiring (``comanip bench --stage-protocol ds102``)."""
    g = p.add_argument_group("simulated DS102 controllers (--stage-protocol ds102)")
    g.add_argument("--ds102-axes", nargs=3, default=["1", "2", "3"], metavar=("X", "Y", "Z"),
                   help="the controller axis (1-6) wired to the frame's x, y, z; negative reverses it "
                        "(default: 1 2 3)")
    g.add_argument("--ds102-pulses-per-um", type=float, default=None,
                   help="pulses per um of each axis (default: one pulse a step of stage.resolution_um)")


def server_options(args) -> dict:
    """The :class:`DS102Controller` keywords of :func:`add_arguments`' options; one-line ConfigError."""
    from comanip.hardware import options
    axes = axes_option(args.ds102_axes)
    options.number("--ds102-pulses-per-um", args.ds102_pulses_per_um, 0, 1e9, low_open=True, unit="pulses/um")
    return {"axes": axes, "pulses_per_um": args.ds102_pulses_per_um}
