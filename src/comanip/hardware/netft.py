"""ATI Net F/T raw data transfer (RDT): codecs, a UDP client and a simulated box.

The Net F/T box listens for UDP requests on port 49152 and streams one record per
sample back to whoever asked. Every field is big-endian:

- request, 8 bytes: ``uint16 header = 0x1234``, ``uint16 command``,
  ``uint32 sample_count`` (0 = stream until told to stop);
- record, 36 bytes: ``uint32 rdt_sequence``, ``uint32 ft_sequence``, ``uint32 status``,
  then ``int32 Fx Fy Fz Tx Ty Tz`` in counts.

Force in the box's force unit is ``counts / counts_per_force`` and torque in its
torque unit is ``counts / counts_per_torque``; this module reports force in mN
(``force_unit_mN`` says how many mN one force unit of the box is: 1000 for a box set
to N) and torque in the box's own torque unit.

Public pieces:

- :func:`encode_request` / :func:`decode_request`, :func:`encode_record` /
  :func:`decode_record` and :class:`Record`: the wire format, strict both ways;
- :class:`NetFTClient`: requests a stream and returns the newest :class:`Reading`,
  counting lost, late and hostile datagrams in :attr:`NetFTClient.stats`;
- :class:`NetFTServer`: a simulated box on a background thread, fed by a callable,
  for the simulated bench and for tests;
- :func:`read_calibration`, :func:`fetch_calibration`, :func:`force_unit_scale_mN`:
  the scaling the box publishes on ``/netftapi2.xml``.

Neither class is shared between threads by its users: one thread owns a client.
"""

from __future__ import annotations

import collections
import dataclasses
import ipaddress
import math
import operator
import re
import select
import socket
import struct
import threading
import time
import urllib.request
from typing import Any, Callable

import numpy as np

__all__ = [
    "RDT_PORT",
    "HEADER",
    "CMD_STOP",
    "CMD_START_REALTIME",
    "CMD_START_BUFFERED",
    "CMD_RESET_LATCH",
    "CMD_BIAS",
    "COMMANDS",
    "REQUEST_SIZE",
    "RECORD_SIZE",
    "STATUS_FAULT",
    "STATUS_SATURATED",
    "Record",
    "encode_request",
    "decode_request",
    "encode_record",
    "decode_record",
    "SensorTimeout",
    "Reading",
    "NetFTStats",
    "NetFTClient",
    "NetFTServerStats",
    "NetFTServer",
    "read_calibration",
    "fetch_calibration",
    "force_unit_scale_mN",
]

RDT_PORT = 49152
HEADER = 0x1234

CMD_STOP = 0x0000
CMD_START_REALTIME = 0x0002
CMD_START_BUFFERED = 0x0003
CMD_RESET_LATCH = 0x0041
CMD_BIAS = 0x0042
COMMANDS = frozenset({CMD_STOP, CMD_START_REALTIME, CMD_START_BUFFERED, CMD_RESET_LATCH, CMD_BIAS})

REQUEST_SIZE = 8
RECORD_SIZE = 36

#: Status bit the simulated box sets when its source fails (NaN, wrong shape, exception);
#: the record then carries zero counts.
STATUS_FAULT = 0x80000000
#: Status bit the simulated box sets when a channel's counts were clipped to the int32 range.
STATUS_SATURATED = 0x00010000

DEFAULT_COUNTS = 1_000_000

_REQUEST = struct.Struct(">HHI")
_RECORD = struct.Struct(">3I6i")
_U32 = 1 << 32
_I32_MIN = -(1 << 31)
_I32_MAX = (1 << 31) - 1
_MAX_DATAGRAM = 65536


# --------------------------------------------------------------------------- codecs

def _checked_int(name: str, value: Any, low: int, high: int) -> int:
    if isinstance(value, bool):
        raise ValueError(f"{name}: expected an integer, got {value!r}")
    try:
        n = operator.index(value)
    except TypeError:
        raise ValueError(f"{name}: expected an integer, got {value!r}") from None
    if not low <= n <= high:
        raise ValueError(f"{name}: {n} is outside [{low}, {high}]")
    return n


def _checked_bytes(what: str, data: Any, size: int) -> bytes:
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise ValueError(f"Net F/T {what}: expected bytes, got {type(data).__name__}")
    data = bytes(data)
    if len(data) != size:
        raise ValueError(f"Net F/T {what} must be {size} bytes, got {len(data)}")
    return data


def encode_request(command: int, sample_count: int = 0) -> bytes:
    """The 8-byte request ``header 0x1234, command, sample_count``.

    ``command`` is one of :data:`COMMANDS`; ``sample_count`` (uint32) is how many
    records to stream, 0 for "until stopped". Anything else raises ValueError.
    """
    cmd = _checked_int("command", command, 0, 0xFFFF)
    if cmd not in COMMANDS:
        raise ValueError(f"unknown Net F/T command 0x{cmd:04x}")
    count = _checked_int("sample_count", sample_count, 0, _U32 - 1)
    return _REQUEST.pack(HEADER, cmd, count)


def decode_request(data: bytes) -> tuple[int, int]:
    """``(command, sample_count)`` from an 8-byte request.

    Raises ValueError for a wrong length, a header other than 0x1234 or an unknown
    command.
    """
    data = _checked_bytes("request", data, REQUEST_SIZE)
    header, cmd, count = _REQUEST.unpack(data)
    if header != HEADER:
        raise ValueError(f"Net F/T request header must be 0x{HEADER:04x}, got 0x{header:04x}")
    if cmd not in COMMANDS:
        raise ValueError(f"unknown Net F/T command 0x{cmd:04x}")
    return cmd, count


@dataclasses.dataclass(frozen=True)
class Record:
    """One RDT record as it travels: sequences, status and six channels in counts.

    ``counts`` is ``(Fx, Fy, Fz, Tx, Ty, Tz)`` in counts (int32 each).
    """

    rdt_sequence: int
    ft_sequence: int
    status: int
    counts: tuple[int, int, int, int, int, int]

    def encode(self) -> bytes:
        """The 36-byte datagram of this record."""
        return encode_record(self.rdt_sequence, self.ft_sequence, self.status, self.counts)


def encode_record(rdt_sequence: int, ft_sequence: int, status: int, counts6) -> bytes:
    """The 36-byte record: three uint32 then six int32 counts, big-endian.

    Raises ValueError for a value outside its type's range or ``counts6`` not holding
    exactly six integers.
    """
    rdt = _checked_int("rdt_sequence", rdt_sequence, 0, _U32 - 1)
    ft = _checked_int("ft_sequence", ft_sequence, 0, _U32 - 1)
    st = _checked_int("status", status, 0, _U32 - 1)
    try:
        values = list(counts6)
    except TypeError:
        raise ValueError(f"counts6: expected six integers, got {counts6!r}") from None
    if len(values) != 6:
        raise ValueError(f"counts6: expected six integers, got {len(values)}")
    counts = [_checked_int(f"counts6[{i}]", v, _I32_MIN, _I32_MAX) for i, v in enumerate(values)]
    return _RECORD.pack(rdt, ft, st, *counts)


def decode_record(data: bytes) -> Record:
    """The :class:`Record` in a 36-byte datagram; ValueError for any other length."""
    data = _checked_bytes("record", data, RECORD_SIZE)
    rdt, ft, st, *counts = _RECORD.unpack(data)
    return Record(rdt, ft, st, tuple(counts))


def _positive(name: str, value: Any) -> float:
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected a positive number, got {value!r}") from None
    if not (math.isfinite(x) and x > 0):
        raise ValueError(f"{name}: expected a positive finite number, got {value!r}")
    return x


# --------------------------------------------------------------------------- client

class SensorTimeout(TimeoutError):
    """No new record came from the Net F/T box within the timeout."""


@dataclasses.dataclass(frozen=True, eq=False)
class Reading:
    """One force/torque sample, converted.

    - ``force_mN``: (3,) Fx, Fy, Fz in mN (read-only array);
    - ``torque``: (3,) Tx, Ty, Tz in the box's torque unit (read-only array);
    - ``rdt_sequence``, ``ft_sequence``: the record's counters;
    - ``status``: the box's status word, 0 when healthy;
    - ``t_received``: ``time.monotonic()`` (s) when the datagram was taken off the socket.
    """

    force_mN: np.ndarray
    torque: np.ndarray
    rdt_sequence: int
    ft_sequence: int
    status: int
    t_received: float

    @property
    def ok(self) -> bool:
        """True when the box reported no fault (status 0)."""
        return self.status == 0


@dataclasses.dataclass(frozen=True)
class NetFTStats:
    """What a :class:`NetFTClient` has seen since it was made.

    - ``received``: well-formed records from the box's address;
    - ``accepted``: those newer than the last accepted one;
    - ``lost``: sequence numbers skipped between accepted records;
    - ``out_of_order``: records dropped because their ``rdt_sequence`` was not newer;
      a late record therefore counts once in ``lost`` (its gap) and once here;
    - ``malformed``: datagrams of the wrong size or from another address, dropped;
    - ``resyncs``: times the sequence jumped back, by more than the reorder window or with
      a newer ``ft_sequence``, and the client took it as a restarted stream;
    - ``rate_hz``: records received per second over the last second (0.0 until measured).
    """

    received: int
    accepted: int
    lost: int
    out_of_order: int
    malformed: int
    resyncs: int
    rate_hz: float


def _bind_host_for(box_ip: str) -> str:
    try:
        loopback = ipaddress.ip_address(box_ip).is_loopback
    except ValueError:
        loopback = False
    return "127.0.0.1" if loopback else "0.0.0.0"


class NetFTClient:
    """A UDP client of one Net F/T box that returns the newest sample on demand.

    ``counts_per_force`` and ``counts_per_torque`` scale counts to the box's units (see
    :func:`read_calibration`); ``force_unit_mN`` is how many mN one force unit of the
    box is (1000 when the box reports N, 4448.22 for lbf; see :func:`force_unit_scale_mN`);
    ``timeout_s`` (s) is how long :meth:`read` waits by default. ``local_address``
    is the ``(host, port)`` to bind, by default an ephemeral port on 127.0.0.1 for a
    loopback box and on all interfaces otherwise.

    Every datagram is treated as hostile: anything that is not 36 bytes from the
    box's own address is counted in ``stats.malformed`` and dropped. Records whose
    ``rdt_sequence`` is not newer than the last accepted one are dropped and counted
    as ``out_of_order``; a jump back by more than ``reorder_window`` records, or one
    whose ``ft_sequence`` (the box's sample counter) is newer than the last accepted
    record's, is taken as a restarted stream instead (``stats.resyncs``: the box numbers
    each stream from 1, and anyone may send it a START). Not thread-safe: one thread owns
    a client.
    """

    def __init__(self, host: str = "127.0.0.1", port: int = RDT_PORT,
                 counts_per_force: float = DEFAULT_COUNTS, counts_per_torque: float = DEFAULT_COUNTS,
                 force_unit_mN: float = 1000.0, timeout_s: float = 0.1, *,
                 local_address: tuple[str, int] | None = None, reorder_window: int = 1000,
                 max_drain: int = 100_000):
        self.counts_per_force = _positive("counts_per_force", counts_per_force)
        self.counts_per_torque = _positive("counts_per_torque", counts_per_torque)
        self.force_unit_mN = _positive("force_unit_mN", force_unit_mN)
        self.timeout_s = self._checked_timeout(timeout_s)
        self.reorder_window = _checked_int("reorder_window", reorder_window, 0, (1 << 31) - 1)
        self._max_drain = _checked_int("max_drain", max_drain, 1, 1 << 30)
        port = _checked_int("port", port, 1, 65535)
        self._box = (socket.gethostbyname(host), port)
        self._host = host
        bind = local_address if local_address is not None else (_bind_host_for(self._box[0]), 0)
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            try:
                self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
            except OSError:
                pass  # the default buffer still works, it just holds fewer records
            self._sock.bind(bind)
            self._sock.setblocking(False)
        except BaseException:
            self._sock.close()
            raise
        self._closed = False
        self._streaming = False
        self._last_seq: int | None = None
        self._last_ft = 0
        self._received = 0
        self._accepted = 0
        self._lost = 0
        self._out_of_order = 0
        self._malformed = 0
        self._resyncs = 0
        self._rate_window: collections.deque[tuple[float, int]] = collections.deque()

    @classmethod
    def from_box(cls, host: str, port: int = RDT_PORT, *, xml_text: str | None = None,
                 http_timeout_s: float = 1.0, **kwargs) -> "NetFTClient":
        """A client scaled by the box's own calibration.

        Parses ``xml_text`` (the content of ``/netftapi2.xml``) or, when it is None,
        fetches it from ``http://host/netftapi2.xml`` within ``http_timeout_s`` (s).
        """
        if xml_text is None:
            xml_text = fetch_calibration(host, timeout_s=http_timeout_s)
        cpf, cpt, force_unit, _torque_unit = read_calibration(xml_text)
        return cls(host, port, counts_per_force=cpf, counts_per_torque=cpt,
                   force_unit_mN=force_unit_scale_mN(force_unit), **kwargs)

    @staticmethod
    def _checked_timeout(timeout_s: Any) -> float:
        try:
            t = float(timeout_s)
        except (TypeError, ValueError):
            raise ValueError(f"timeout_s: expected a number of seconds, got {timeout_s!r}") from None
        if not (math.isfinite(t) and t >= 0):
            raise ValueError(f"timeout_s: expected a finite number >= 0, got {timeout_s!r}")
        return t

    # -- addresses and state

    @property
    def box_address(self) -> tuple[str, int]:
        """``(ip, port)`` of the box this client talks to."""
        return self._box

    @property
    def local_address(self) -> tuple[str, int]:
        """``(ip, port)`` this client receives records on."""
        return self._sock.getsockname()[:2]

    @property
    def closed(self) -> bool:
        return self._closed

    @property
    def stats(self) -> NetFTStats:
        """Counters since construction, see :class:`NetFTStats`."""
        return NetFTStats(self._received, self._accepted, self._lost, self._out_of_order,
                          self._malformed, self._resyncs, self._rate())

    # -- commands

    def _send(self, command: int, sample_count: int = 0) -> None:
        if self._closed:
            raise RuntimeError("NetFTClient is closed")
        self._sock.sendto(encode_request(command, sample_count), self._box)

    def start(self, sample_count: int = 0) -> None:
        """Ask the box for real-time streaming (command 0x0002); 0 = until stopped.

        Records still queued from an earlier stream are discarded first and the
        sequence tracking restarts, since the box numbers each stream from 1.
        """
        self._discard_pending()
        self._last_seq = None
        self._send(CMD_START_REALTIME, sample_count)
        self._streaming = True

    def stop(self) -> None:
        """Ask the box to stop streaming (command 0x0000)."""
        self._send(CMD_STOP)
        self._streaming = False

    def bias(self) -> None:
        """Ask the box to tare (command 0x0042): later records read zero at the current load.

        Records already in flight are not biased yet.
        """
        self._send(CMD_BIAS)

    def reset_latch(self) -> None:
        """Ask the box to reset its threshold latch (command 0x0041)."""
        self._send(CMD_RESET_LATCH)

    # -- reception

    def _discard_pending(self) -> None:
        if self._closed:
            raise RuntimeError("NetFTClient is closed")
        for _ in range(self._max_drain):
            try:
                self._sock.recvfrom(_MAX_DATAGRAM)
            except (BlockingIOError, InterruptedError):
                return
            except ConnectionError:
                continue

    def _accept(self, data: bytes, addr: Any) -> Record | None:
        if len(data) != RECORD_SIZE or tuple(addr[:2]) != self._box:
            self._malformed += 1
            return None
        rec = decode_record(data)
        self._received += 1
        if self._last_seq is not None:
            ahead = (rec.rdt_sequence - self._last_seq) % _U32
            # The box's own sample counter tells a late datagram (sampled a little earlier than
            # the last one) from a stream the box restarted (numbered back, but sampled later:
            # a START from anyone numbers the stream from 1 again).
            ft_ahead = (rec.ft_sequence - self._last_ft) % _U32
            later_sample = 0 < ft_ahead < (1 << 31)
            late_sample = ft_ahead >= (1 << 31) and _U32 - ft_ahead <= self.reorder_window
            if late_sample or (ahead == 0 and not later_sample):
                self._out_of_order += 1
                return None
            if 0 < ahead < (1 << 31):
                self._lost += ahead - 1
            elif later_sample or _U32 - ahead > self.reorder_window:
                self._resyncs += 1
            else:
                self._out_of_order += 1
                return None
        self._last_seq = rec.rdt_sequence
        self._last_ft = rec.ft_sequence
        self._accepted += 1
        return rec

    def _drain(self, collect: list | None = None) -> tuple[Record, float] | None:
        newest = None
        received_before = self._received
        t = 0.0
        for _ in range(self._max_drain):
            try:
                data, addr = self._sock.recvfrom(_MAX_DATAGRAM)
            except (BlockingIOError, InterruptedError):
                break
            except ConnectionError:
                continue  # an ICMP error reported on the socket: not a datagram
            t = time.monotonic()
            rec = self._accept(data, addr)
            if rec is not None:
                newest = (rec, t)
                if collect is not None:
                    collect.append(rec)
        if self._received > received_before:
            self._note_rate(t)
        return newest

    def _note_rate(self, t: float) -> None:
        w = self._rate_window
        w.append((t, self._received))
        while len(w) > 2 and t - w[0][0] > 1.0:
            w.popleft()

    def _rate(self) -> float:
        w = self._rate_window
        if len(w) < 2 or w[-1][0] <= w[0][0]:
            return 0.0
        return (w[-1][1] - w[0][1]) / (w[-1][0] - w[0][0])

    def _scaled(self, counts) -> tuple[np.ndarray, np.ndarray]:
        """Read-only (force mN, torque) arrays of (6,) counts."""
        c = np.asarray(counts, dtype=float)
        force = c[:3] / self.counts_per_force * self.force_unit_mN
        torque = c[3:] / self.counts_per_torque
        force.setflags(write=False)
        torque.setflags(write=False)
        return force, torque

    def _reading(self, rec: Record, t: float) -> Reading:
        force, torque = self._scaled(rec.counts)
        return Reading(force, torque, rec.rdt_sequence, rec.ft_sequence, rec.status, t)

    def read(self, timeout_s: float | None = None) -> Reading:
        """The newest record that arrived since the last call, as a :class:`Reading`.

        Drains everything queued on the socket without blocking and keeps the newest
        accepted record; when none is queued, waits up to ``timeout_s`` (s; default
        the client's ``timeout_s``) for one. Raises :class:`SensorTimeout` when
        nothing new arrives in time. A reading with a nonzero status is returned
        (``ok`` is False), not raised.
        """
        return self._reading(*self._wait(timeout_s))

    def _wait(self, timeout_s: float | None, collect: list | None = None) -> tuple[Record, float]:
        """Drain the socket; if nothing new came, wait for it up to ``timeout_s`` (s; default
        the client's). The newest accepted record and when it arrived; ``collect`` gets
        every accepted record. :class:`SensorTimeout` when none arrives in time."""
        if self._closed:
            raise RuntimeError("NetFTClient is closed")
        timeout = self.timeout_s if timeout_s is None else self._checked_timeout(timeout_s)
        deadline = time.monotonic() + timeout
        while True:
            newest = self._drain(collect)
            if newest is not None:
                return newest
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise SensorTimeout(f"no Net F/T record from {self._box[0]}:{self._box[1]} "
                                    f"within {timeout:g} s")
            select.select([self._sock], [], [], remaining)

    def read_mean(self, timeout_s: float | None = None) -> Reading:
        """The mean of every record that arrived since the last call, as one :class:`Reading`.

        As :meth:`read` (the same waiting and :class:`SensorTimeout`), but the force and
        torque are the means over all the accepted records drained (at 1 kHz and a 100 Hz
        planning rate, about ten: the noise falls by their square root). The sequence
        numbers and time are the newest record's; the status is the OR of all of theirs, so
        one faulty record makes the whole reading faulty.
        """
        records: list = []
        reading = self._reading(*self._wait(timeout_s, records))
        force, torque = self._scaled(np.mean([r.counts for r in records], axis=0))
        status = 0
        for r in records:
            status |= r.status
        return dataclasses.replace(reading, force_mN=force, torque=torque, status=status)

    def close(self) -> None:
        """Stop the stream (best effort) and close the socket; safe to call twice."""
        if self._closed:
            return
        if self._streaming:
            try:
                self._send(CMD_STOP)
            except OSError:
                pass
        self._closed = True
        self._sock.close()

    def __enter__(self) -> "NetFTClient":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"NetFTClient({self._host!r}, {self._box[1]}, closed={self._closed})"


# --------------------------------------------------------------------------- simulated box

@dataclasses.dataclass(frozen=True)
class NetFTServerStats:
    """What a :class:`NetFTServer` has done.

    - ``samples``: source calls (one per tick, streaming or not);
    - ``sent``: records sent;
    - ``dropped``: records numbered but not sent because the source returned None;
    - ``skipped``: sequence numbers skipped on request (:meth:`NetFTServer.skip_sequence`);
    - ``requests``: well-formed requests handled;
    - ``malformed_requests``: datagrams ignored as not a valid request.
    """

    samples: int
    sent: int
    dropped: int
    skipped: int
    requests: int
    malformed_requests: int


class NetFTServer:
    """A simulated Net F/T box: answers RDT requests and streams records from ``source``.

    ``source()`` is called from the server's thread once per tick at ``rate_hz`` (Hz),
    streaming or not, and returns the force in mN as a (3,) array, or (6,) with the
    torque in the box's torque unit appended, or None for a sample lost on the wire
    (its sequence number is used, nothing is sent).
    A non-finite value, a wrong shape or an exception gives a record with status
    :data:`STATUS_FAULT` and zero counts; counts beyond int32 are clipped and flagged
    with :data:`STATUS_SATURATED`. Counts are ``force_mN / force_unit_mN *
    counts_per_force`` and ``torque * counts_per_torque``, rounded.

    Start, stop, bias and latch-reset requests are taken from any address; a start
    streams to the address that sent it, numbering records from 1. Bias subtracts the
    latest valid sample from later ones. Malformed requests are counted and ignored.
    Listens on 127.0.0.1 by default; ``port=0`` picks a free port, see :attr:`address`.
    """

    def __init__(self, host: str = "127.0.0.1", port: int = 0,
                 counts_per_force: float = DEFAULT_COUNTS, counts_per_torque: float = DEFAULT_COUNTS,
                 force_unit_mN: float = 1000.0, source: Callable[[], Any] | None = None,
                 rate_hz: float = 1000.0):
        self.counts_per_force = _positive("counts_per_force", counts_per_force)
        self.counts_per_torque = _positive("counts_per_torque", counts_per_torque)
        self.force_unit_mN = _positive("force_unit_mN", force_unit_mN)
        self.rate_hz = _positive("rate_hz", rate_hz)
        if self.rate_hz > 100_000:
            raise ValueError(f"rate_hz: at most 100000 Hz, got {rate_hz!r}")
        self._bind = (host, _checked_int("port", port, 0, 65535))
        self._source = source if source is not None else (lambda: np.zeros(3))
        if not callable(self._source):
            raise ValueError(f"source: expected a callable, got {source!r}")
        self._sock: socket.socket | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._target: tuple[str, int] | None = None
        self._streaming = False
        self._remaining = 0
        self._rdt_seq = 0
        self._ft_seq = 0
        self._skip = 0
        self._bias = np.zeros(6)
        self._last_valid = np.zeros(6)
        self._samples = self._sent = self._dropped = self._skipped = 0
        self._requests = self._malformed = 0

    # -- lifecycle

    def start(self) -> "NetFTServer":
        """Bind the socket and start the streaming thread; returns self."""
        if self._sock is not None:
            raise RuntimeError("NetFTServer already started")
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            sock.bind(self._bind)
            sock.setblocking(False)
        except BaseException:
            sock.close()
            raise
        self._sock = sock
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name=f"NetFTServer:{self.address[1]}",
                                        daemon=True)
        self._thread.start()
        return self

    def close(self) -> None:
        """Stop the thread and close the socket; safe to call twice."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        if self._sock is not None:
            self._sock.close()
            self._sock = None

    def __enter__(self) -> "NetFTServer":
        if self._sock is None:
            self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- views and test hooks

    @property
    def address(self) -> tuple[str, int]:
        """``(host, port)`` the box listens on; only after :meth:`start`."""
        if self._sock is None:
            raise RuntimeError("NetFTServer is not started")
        return self._sock.getsockname()[:2]

    @property
    def streaming(self) -> bool:
        """True while the box streams to a client."""
        with self._lock:
            return self._streaming

    @property
    def stats(self) -> NetFTServerStats:
        """Counters since construction, see :class:`NetFTServerStats`."""
        with self._lock:
            return NetFTServerStats(self._samples, self._sent, self._dropped, self._skipped,
                                    self._requests, self._malformed)

    def skip_sequence(self, n: int = 1) -> None:
        """Skip ``n`` rdt sequence numbers before the next record, as if ``n`` were lost."""
        n = _checked_int("n", n, 0, 1 << 31)
        with self._lock:
            self._skip += n

    # -- the thread

    def _run(self) -> None:
        period = 1.0 / self.rate_hz
        next_t = time.monotonic()
        sock = self._sock
        while not self._stop.is_set():
            now = time.monotonic()
            if now >= next_t:
                self._tick()
                next_t += period
                if now - next_t > 10 * period:
                    next_t = now + period  # fell far behind: resume the rate, don't burst
            wait = min(max(next_t - time.monotonic(), 0.0), 0.05)
            try:
                ready, _, _ = select.select([sock], [], [], wait)
            except (OSError, ValueError):
                return
            if ready:
                self._serve_requests(sock)

    def _serve_requests(self, sock: socket.socket) -> None:
        for _ in range(64):
            try:
                data, addr = sock.recvfrom(_MAX_DATAGRAM)
            except (BlockingIOError, InterruptedError):
                return
            except ConnectionError:
                continue
            except OSError:
                return
            try:
                command, count = decode_request(data)
            except ValueError:
                with self._lock:
                    self._malformed += 1
                continue
            with self._lock:
                self._requests += 1
                if command in (CMD_START_REALTIME, CMD_START_BUFFERED):
                    self._target = (addr[0], addr[1])
                    self._streaming = True
                    self._remaining = count
                    self._rdt_seq = 0
                elif command == CMD_STOP:
                    self._streaming = False
                elif command == CMD_BIAS:
                    self._bias = self._last_valid.copy()
                # CMD_RESET_LATCH: this simulated box has no threshold latch to reset

    def _sample(self) -> tuple[np.ndarray | None, bool]:
        """The source's value as a (6,) array in (mN, torque unit), and whether it failed."""
        try:
            value = self._source()
        except Exception:
            return None, True
        if value is None:
            return None, False
        try:
            arr = np.asarray(value, dtype=float).reshape(-1)
        except (TypeError, ValueError):
            return None, True
        if arr.shape == (3,):
            arr = np.concatenate([arr, np.zeros(3)])
        if arr.shape != (6,) or not np.all(np.isfinite(arr)):
            return None, True
        return arr, False

    def _counts(self, value: np.ndarray) -> tuple[tuple[int, ...], int]:
        scale = np.array([self.counts_per_force / self.force_unit_mN] * 3 + [self.counts_per_torque] * 3)
        raw = np.rint((value - self._bias) * scale)
        status = 0
        if np.any(raw > _I32_MAX) or np.any(raw < _I32_MIN):
            status |= STATUS_SATURATED
            raw = np.clip(raw, _I32_MIN, _I32_MAX)
        return tuple(int(c) for c in raw), status

    def _tick(self) -> None:
        value, fault = self._sample()
        with self._lock:
            self._samples += 1
            self._ft_seq = (self._ft_seq + 1) % _U32
            if value is not None:
                self._last_valid = value
            if not self._streaming or self._target is None:
                return
            self._rdt_seq = (self._rdt_seq + 1 + self._skip) % _U32
            self._skipped += self._skip
            self._skip = 0
            if self._remaining:
                self._remaining -= 1
                if self._remaining == 0:
                    self._streaming = False
            if value is None and not fault:
                self._dropped += 1
                return
            if fault:
                counts, status = (0,) * 6, STATUS_FAULT
            else:
                counts, status = self._counts(value)
            datagram = encode_record(self._rdt_seq, self._ft_seq, status, counts)
            target = self._target
        try:
            self._sock.sendto(datagram, target)
        except OSError:
            return  # the client went away; a real box keeps going too
        with self._lock:
            self._sent += 1


# --------------------------------------------------------------------------- calibration

_FORCE_UNITS_mN = {
    "n": 1000.0,
    "mn": 1.0,
    "kn": 1.0e6,
    "lbf": 4448.2216152605,
    "klbf": 4448221.6152605,
    "kgf": 9806.65,
    "gf": 9.80665,
}


def force_unit_scale_mN(unit: str) -> float:
    """How many mN one force unit of the box is: ``"N"`` -> 1000.0, ``"lbf"`` -> 4448.22.

    Knows N, mN, kN, lbf, klbf, kgf and gf (case-insensitive); ValueError otherwise.
    """
    key = str(unit).strip().lower()
    if key not in _FORCE_UNITS_mN:
        raise ValueError(f"unknown Net F/T force unit {unit!r} (known: N, mN, kN, lbf, klbf, kgf, gf)")
    return _FORCE_UNITS_mN[key]


def _tag(xml_text: str, tag: str) -> str:
    m = re.search(rf"<{tag}(?:\s[^>]*)?>([^<]*)</{tag}\s*>", xml_text)
    if m is None:
        raise ValueError(f"Net F/T calibration: tag <{tag}> not found")
    return m.group(1).strip()


def _count_scale(xml_text: str, tag: str) -> float:
    text = _tag(xml_text, tag)
    try:
        value = int(text)
    except ValueError:
        try:
            value = float(text)
        except ValueError:
            raise ValueError(f"Net F/T calibration: <{tag}> is not a number: {text[:40]!r}") from None
    if not (math.isfinite(value) and value > 0):
        raise ValueError(f"Net F/T calibration: <{tag}> must be positive, got {text[:40]!r}")
    return value


def read_calibration(xml_text: str) -> tuple[float, float, str, str]:
    """``(counts_per_force, counts_per_torque, force_unit, torque_unit)`` from ``/netftapi2.xml``.

    Reads the tags ``cfgcpf``, ``cfgcpt``, ``scfgfu`` and ``scfgtu`` of the text given
    (no entity expansion, no network). ValueError naming the tag when one is missing
    or not a positive number.
    """
    if not isinstance(xml_text, str):
        raise ValueError(f"Net F/T calibration: expected text, got {type(xml_text).__name__}")
    cpf = _count_scale(xml_text, "cfgcpf")
    cpt = _count_scale(xml_text, "cfgcpt")
    force_unit = _tag(xml_text, "scfgfu")
    torque_unit = _tag(xml_text, "scfgtu")
    if not force_unit:
        raise ValueError("Net F/T calibration: <scfgfu> is empty")
    if not torque_unit:
        raise ValueError("Net F/T calibration: <scfgtu> is empty")
    return cpf, cpt, force_unit, torque_unit


def fetch_calibration(host: str, timeout_s: float = 1.0, path: str = "/netftapi2.xml") -> str:
    """The text of ``http://host/netftapi2.xml`` (at most 1 MB), for :func:`read_calibration`.

    ``host`` may carry a port (``"192.168.1.1:80"``); ``timeout_s`` (s) bounds the
    connection and each read.
    """
    timeout = _positive("timeout_s", timeout_s)
    with urllib.request.urlopen(f"http://{host}{path}", timeout=timeout) as reply:
        return reply.read(1 << 20).decode("utf-8", errors="replace")
