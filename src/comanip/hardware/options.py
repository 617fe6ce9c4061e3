"""Checks of the hardware commands' options, before anything starts or moves.

Each check raises :class:`comanip.config.ConfigError` naming the flag, what it expects and
what it got; the command line prints that as one line (``comanip: ...``) and exits 2.
"""

from __future__ import annotations

import math
import os
import tempfile
from pathlib import Path

from comanip.config import ConfigError

__all__ = ["number", "integer", "port", "listen_host", "connect_host", "output_file", "append_file"]


def _range(low, high, low_open: bool, high_open: bool) -> str:
    if low is not None and high is not None:
        return f"a number in {'(' if low_open else '['}{low:g}, {high:g}{')' if high_open else ']'}"
    if low is not None:
        return f"a finite number {'>' if low_open else '>='} {low:g}"
    if high is not None:
        return f"a finite number {'<' if high_open else '<='} {high:g}"
    return "a finite number"


def number(flag: str, value, low: float | None = None, high: float | None = None, *,
           low_open: bool = False, high_open: bool = False, unit: str = ""):
    """``value`` as a float if it is finite and within the range; None stays None."""
    if value is None:
        return None
    try:
        x = float(value)
    except (TypeError, ValueError):
        x = math.nan
    ok = math.isfinite(x) and (low is None or (x > low if low_open else x >= low)) \
        and (high is None or (x < high if high_open else x <= high))
    if not ok:
        raise ConfigError(f"{flag}: expected {_range(low, high, low_open, high_open)}"
                          f"{' ' + unit if unit else ''}, got {value!r}")
    return x


def integer(flag: str, value, low: int | None = None, high: int | None = None):
    """``value`` as an int within ``[low, high]``; None stays None."""
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, int) \
            or (low is not None and value < low) or (high is not None and value > high):
        if low is not None and high is not None:
            want = f"an integer in [{low}, {high}]"
        elif low is not None:
            want = f"an integer >= {low}"
        else:
            want = "an integer"
        raise ConfigError(f"{flag}: expected {want}, got {value!r}")
    return value


def port(flag: str, value):
    """A TCP/UDP port, 1-65535; None stays None."""
    return integer(flag, value, 1, 65535)


def listen_host(flag: str, host: str) -> str:
    """A host this machine can listen on (an IPv4 name or address of its own: 127.0.0.1 by
    default): tried with a UDP socket bound to a free port, closed at once."""
    import socket
    try:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
            sock.bind((host, 0))
    except socket.gaierror as e:
        raise ConfigError(f"{flag}: {host!r} is no IPv4 name or address this machine resolves ({e.strerror})") from None
    except (OSError, OverflowError, TypeError, UnicodeError) as e:
        raise ConfigError(f"{flag}: cannot listen on {host!r} ({getattr(e, 'strerror', None) or e})") from None
    return host


def connect_host(flag: str, host: str) -> str:
    """A host name or address that resolves (IPv4), for a client to connect to."""
    import socket
    try:
        socket.getaddrinfo(host, None, socket.AF_INET)
    except socket.gaierror as e:
        raise ConfigError(f"{flag}: {host!r} is no IPv4 name or address this machine resolves ({e.strerror})") from None
    except (UnicodeError, TypeError, ValueError) as e:
        raise ConfigError(f"{flag}: {host!r} is not a host name ({e})") from None
    return host


def output_file(flag: str, path) -> Path | None:
    """A file that will be written whole (through :mod:`comanip.files`: a temporary file in
    its folder, then a rename): its folder must exist and take a new file, and the path must
    not be a folder. Nothing is left behind by the check."""
    if path is None:
        return None
    p = Path(path)
    if p.is_dir():
        raise ConfigError(f"{flag} {path}: is a directory")
    folder = p.parent
    if not folder.is_dir():
        raise ConfigError(f"{flag} {path}: no such directory {str(folder)!r}")
    try:
        fd, name = tempfile.mkstemp(prefix=f".{p.name}.", suffix=".check", dir=folder)
    except OSError as e:
        raise ConfigError(f"{flag} {path}: cannot write in {str(folder)!r}: {e.strerror or e}") from None
    os.close(fd)
    os.unlink(name)
    return p


def append_file(flag: str, path) -> Path | None:
    """A log appended to line by line: its folders are made, and it is opened for appending
    once (and created empty if it was not there)."""
    if path is None:
        return None
    p = Path(path)
    if p.is_dir():
        raise ConfigError(f"{flag} {path}: is a directory")
    try:
        p.parent.mkdir(parents=True, exist_ok=True)
        with p.open("a", encoding="utf-8"):
            pass
    except OSError as e:
        raise ConfigError(f"{flag} {path}: cannot append: {e.strerror or e}") from None
    return p
