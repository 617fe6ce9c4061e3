"""Writing files so that a kill at any instant leaves either the old file or the new one.

Every output of comanip (logs, metrics, summaries, figures, parameter files) is written to
a temporary file in the same folder, flushed to disk and renamed over its target
(``os.replace`` is atomic on POSIX and Windows within one file system). A reader, or a run
that resumes, never sees half a file. The new file gets the permissions a plain ``open`` would
give it (``0o666`` less the umask), or those of the file it replaces.
"""

from __future__ import annotations

import contextlib
import os
import secrets
import stat
from pathlib import Path
from typing import Iterator

__all__ = ["atomic_path", "write_text", "write_bytes", "save_figure"]


@contextlib.contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """A temporary path beside ``path`` to write to; renamed over ``path`` when the block ends
    without an exception, removed otherwise.

    >>> with atomic_path("out/run.csv") as tmp:       # doctest: +SKIP
    ...     tmp.write_text("...")
    """
    path = Path(path)
    tmp = _new_file_beside(path)
    try:
        yield tmp
        with open(tmp, "rb+") as fh:               # what was written reaches the disk before the rename
            os.fsync(fh.fileno())
        _keep_mode(path, tmp)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise


def _new_file_beside(path: Path) -> Path:
    """An empty, new file ``.<name>.<random>.tmp`` in ``path``'s folder, with the permissions a
    newly opened file gets (the umask applies, as for ``open``; ``tempfile.mkstemp`` would make
    it readable by its owner alone)."""
    for _ in range(100):
        tmp = path.parent / f".{path.name}.{secrets.token_hex(4)}.tmp"
        try:
            os.close(os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666))
        except FileExistsError:
            continue
        return tmp
    raise FileExistsError(f"no free temporary name beside {path}")


def _keep_mode(path: Path, tmp: Path) -> None:
    """Give the written ``tmp`` the permissions of the file ``path`` it replaces, if there is one
    (after the writing: a read-only target's mode would have refused it). Best effort: some
    file systems refuse a chmod."""
    try:
        mode = stat.S_IMODE(os.stat(path).st_mode)
    except OSError:
        return
    with contextlib.suppress(OSError):
        os.chmod(tmp, mode)


def write_text(path: str | Path, text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically; returns ``path``."""
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="utf-8")
    return Path(path)


def write_bytes(path: str | Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically; returns ``path``."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)
    return Path(path)


def save_figure(fig, path: str | Path, **savefig_kwargs) -> Path:
    """``fig.savefig(path, ...)`` atomically (the format is taken from ``path``'s suffix)."""
    path = Path(path)
    savefig_kwargs.setdefault("format", path.suffix.lstrip(".") or "png")
    with atomic_path(path) as tmp:
        fig.savefig(tmp, **savefig_kwargs)
    return path


class FileTooLarge(ValueError):
    """A file holds more bytes than its reader takes (:func:`read_bounded`)."""


def read_bounded(path: str | Path, max_bytes: int) -> bytes:
    """The bytes of a file that should be small (a scenario, a ports file, a calibration page):
    OSError if it cannot be read, :class:`FileTooLarge` if it holds more than ``max_bytes``. The
    read stops there, so a path such as /dev/zero ends it too."""
    with Path(path).open("rb") as fh:
        raw = fh.read(max_bytes + 1)
    if len(raw) > max_bytes:
        raise FileTooLarge(f"larger than {max_bytes:,} bytes")
    return raw


def read_json(path: str | Path, max_bytes: int = 1_000_000):
    """The JSON value of a small file (a ports file, a timing report): OSError if it cannot be
    read, ValueError if it holds more than ``max_bytes`` bytes (:func:`read_bounded`) or is not
    JSON."""
    import json
    return json.loads(read_bounded(path, max_bytes).decode("utf-8"))
