"""`kill -9` of `comanip evaluate` or `comanip tune` takes its pool of worker processes with it."""

from __future__ import annotations

import signal
import subprocess
import sys
import time

import psutil
import pytest


def _gone(pid: int) -> bool:
    try:
        return psutil.Process(pid).status() == psutil.STATUS_ZOMBIE
    except psutil.NoSuchProcess:
        return True


def _wait_gone(pids, within_s: float) -> list[int]:
    """Poll until every pid has ended or ``within_s`` has passed; return those left."""
    deadline = time.monotonic() + within_s
    while True:
        left = [p for p in pids if not _gone(p)]
        if not left or time.monotonic() > deadline:
            return left
        time.sleep(0.02)


def _kill_main_and_check_children(cmd, n_children: int, log) -> None:
    with open(log, "w") as err:
        proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=err)
    children: list[psutil.Process] = []
    try:
        main = psutil.Process(proc.pid)
        start = time.monotonic()
        while proc.poll() is None and len(children) < n_children and time.monotonic() < start + 60:
            time.sleep(0.02)
            children = main.children(recursive=True)
        assert len(children) >= n_children, \
            f"no pool seen after {time.monotonic() - start:.1f} s (rc {proc.poll()}): {log.read_text()[-2000:]}"
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
        left = _wait_gone([c.pid for c in children], within_s=2.0)
        assert not left, f"workers {left} outlived their parent"
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        for c in children:                          # the ones this test started, if they are left
            try:
                c.kill()
            except psutil.NoSuchProcess:
                pass


def test_workers_of_a_killed_evaluate_end(tmp_path):
    _kill_main_and_check_children(
        [sys.executable, "-m", "comanip.cli", "evaluate", "--episodes", "200", "--noise", "0.5",
         "--methods", "comparative", "--workers", "2", "--out", str(tmp_path / "ev")], 2, tmp_path / "err.txt")


def test_workers_of_a_killed_tune_end(tmp_path):
    _kill_main_and_check_children(
        [sys.executable, "-m", "comanip.cli", "tune", "--trials", "200", "--storage", f"sqlite:///{tmp_path / 't.db'}",
         "--scenarios", "1", "--max-steps", "100", "--workers", "2", "--out", str(tmp_path / "t.toml"),
         "--no-progress"], 2, tmp_path / "err.txt")


@pytest.mark.skipif(sys.platform == "win32", reason="no SIGKILL")
def test_the_portable_watch_ends_a_worker_without_prctl():
    script = ("import os, signal\n"
              "from concurrent.futures import ProcessPoolExecutor\n"
              "from comanip.executors import die_with_parent\n"
              "pool = ProcessPoolExecutor(1, initializer=die_with_parent, initargs=(None, False, 0.05))\n"
              "print(pool.submit(os.getpid).result(), flush=True)\n"
              "os.kill(os.getpid(), signal.SIGKILL)\n")
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=60)
    assert proc.returncode == -signal.SIGKILL, proc.stderr[-2000:]
    worker = int(proc.stdout.strip())
    try:
        assert not _wait_gone([worker], within_s=2.0), "the worker outlived its parent"
    finally:
        if not _gone(worker):
            psutil.Process(worker).kill()
