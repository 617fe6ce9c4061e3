"""A stage controller's ASCII dialect over TCP, served from daemon threads.

:class:`LineServer` holds what every dialect's server needs (connections, idle time-outs,
eviction of idle connections, lines that are too long, one request at a time across all
connections); a dialect gives its line terminator and its :meth:`LineServer.answer`.
:class:`StageServer` serves the line protocol of :mod:`comanip.hardware.stage.line`;
:class:`comanip.hardware.ds102_sim.DS102Server` the Suruga Seiki DS102 dialect.
"""

from __future__ import annotations

import dataclasses
import math
import select
import socket
import threading
import time

from comanip.hardware.stage.base import Stage, one_line
from comanip.hardware.stage.line import MAX_LINE_BYTES, answer_line

__all__ = ["StageServerStats", "LineServer", "StageServer"]


@dataclasses.dataclass(frozen=True)
class StageServerStats:
    """What a stage server has heard: request ``lines`` (long ones too),
    ``move_requests`` (move lines, refused or not), ``moves`` carried out,
    ``errors`` (refusals) and ``connections`` accepted."""

    lines: int
    move_requests: int
    moves: int
    errors: int
    connections: int


class LineServer:
    """A line-based ASCII dialect over TCP in front of a stage, served from daemon threads.

    Listens on ``host`` (127.0.0.1 by default) and ``port`` (0 picks a free one, see
    :attr:`address`); serves up to ``max_clients`` connections at once, one request
    at a time across all of them. Lines end with :attr:`terminator`; a line longer than
    :data:`MAX_LINE_BYTES` is answered :meth:`refusal` ``("line too long")`` once and skipped.

    A connection that sends nothing for ``idle_timeout_s`` (s) is closed. When all
    ``max_clients`` are in use, a new connection takes the place of the one idle the
    longest, if that one has been idle ``evict_idle_s`` (s) or more; otherwise it is
    refused (:meth:`refusal` ``("busy")``) and closed.

    A dialect overrides :meth:`answer` (one request line, without its terminator, to the
    reply bytes or None for no reply), and may override :meth:`refusal` and :attr:`terminator`.
    """

    #: The bytes that end a request line (a ``\\r`` before a ``\\n`` terminator is dropped).
    terminator = b"\n"
    #: Prefix of the server's thread names.
    thread_name = "LineServer"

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
        accept = threading.Thread(target=self._accept_loop, name=f"{self.thread_name}:{self.address[1]}", daemon=True)
        self._threads.append(accept)
        accept.start()

    # -- what a dialect gives

    def answer(self, line: bytes) -> bytes | None:
        """The reply (bytes, with its terminator) to one request ``line`` (without its
        terminator), or None for no reply. Called with the stage lock held."""
        raise NotImplementedError

    def refusal(self, reason: str) -> bytes:
        """What a connection is told before it is refused or closed (``busy``, ``idle``,
        ``idle timeout``, ``line too long``); empty for a dialect that says nothing."""
        return b""

    # -- public

    @property
    def address(self) -> tuple[str, int]:
        """``(host, port)`` the server listens on (or did, once closed)."""
        return self._address

    @property
    def url(self) -> str:
        """``socket://host:port`` for a pyserial-based driver."""
        host, port = self.address
        return f"socket://{host}:{port}"

    @property
    def stats(self) -> StageServerStats:
        """Counters since construction, see :class:`StageServerStats`."""
        with self._stats_lock:
            return StageServerStats(**self._counts)

    def count(self, **inc: int) -> None:
        """Add to the counters of :attr:`stats` (``lines=1``, ``moves=1``, ...)."""
        with self._stats_lock:
            for k, v in inc.items():
                self._counts[k] += v

    # -- serving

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
                    conn.sendall(self.refusal("busy"))
                except OSError:
                    pass
                conn.close()
                continue
            self.count(connections=1)
            with self._clients_lock:
                self._clients.add(conn)
                self._active[conn] = time.monotonic()
            t = threading.Thread(target=self._serve, args=(conn,), daemon=True,
                                 name=f"{self.thread_name}:{self.address[1]}:client")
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
        self._hang_up(oldest, self.refusal("idle"))
        return True

    @staticmethod
    def _hang_up(conn: socket.socket, message: bytes) -> None:
        try:
            if message:
                conn.sendall(message)
        except OSError:
            pass
        try:
            conn.shutdown(socket.SHUT_RDWR)     # its thread sees the end and closes it
        except OSError:
            pass

    def _reply(self, line: bytes) -> bytes | None:
        with self._stage_lock:
            return self.answer(line)

    def _serve(self, conn: socket.socket) -> None:
        term = self.terminator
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
                        self._hang_up(conn, self.refusal("idle timeout"))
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
                    end = buffer.find(term)
                    if end < 0:
                        break
                    line, buffer = buffer[:end], buffer[end + len(term):]
                    if discarding:
                        discarding = False
                        continue
                    if len(line) + len(term) > MAX_LINE_BYTES:
                        self.count(lines=1, errors=1)
                        out.append(self.refusal("line too long"))
                        continue
                    reply = self._reply(line.rstrip(b"\r") if term == b"\n" else line)
                    if reply:
                        out.append(reply)
                if len(buffer) >= MAX_LINE_BYTES:
                    if not discarding:
                        self.count(lines=1, errors=1)
                        out.append(self.refusal("line too long"))
                    discarding = True
                    buffer = b""
                if any(out):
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

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class StageServer(LineServer):
    """The line protocol (:mod:`comanip.hardware.stage.line`) over TCP in front of a stage.

    As :class:`LineServer`; garbage, lines over 256 bytes, non-ASCII bytes and non-finite
    numbers are answered ``ERR ...`` and never reach the stage; a refused connection is told
    ``ERR busy``, an evicted one ``ERR idle: ...``, a timed-out one ``ERR idle timeout``.
    """

    terminator = b"\n"
    thread_name = "StageServer"

    def refusal(self, reason: str) -> bytes:
        if reason == "idle":
            return b"ERR idle: closed for a new connection\n"
        return f"ERR {reason}\n".encode("ascii")

    def answer(self, line: bytes) -> bytes:
        self.count(lines=1)
        try:
            text = line.decode("ascii")
        except UnicodeDecodeError:
            reply, moved = "ERR syntax not ASCII", False
        else:
            if not text.isprintable():
                reply, moved = "ERR syntax control characters", False
            else:
                try:
                    reply, moved = answer_line(self.stage, text)
                except Exception as e:  # the stage failed: say so, keep serving
                    reply, moved = f"ERR stage {one_line(e)}", False
                if text.split()[:1] in (["MOVR"], ["MOVA"], ["MOVW"]):
                    self.count(move_requests=1)
                if moved and (reply == "OK" or reply.startswith("POS")):
                    self.count(moves=1)
        if reply.startswith("ERR"):
            self.count(errors=1)
        return (reply + "\n").encode("ascii", errors="replace")
