"""No orphans: a bench or a demo killed with SIGKILL leaves no process and no shared memory."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import psutil
import pytest

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc and /dev/shm")


def _wait_for(condition, timeout_s, what):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = condition()
        if value:
            return value
        time.sleep(0.02)
    raise AssertionError(f"not within {timeout_s:g} s: {what}")


def _alive(procs):
    out = []
    for p in procs:
        try:
            if p.is_running() and p.status() != psutil.STATUS_ZOMBIE:
                out.append(p)
        except psutil.NoSuchProcess:
            pass
    return out


def _segments(procs):
    """The /dev/shm files these processes have mapped."""
    names = set()
    for p in procs:
        try:
            for m in p.memory_maps(grouped=False):
                if m.path.startswith("/dev/shm/"):
                    names.add(m.path)
        except (psutil.NoSuchProcess, psutil.AccessDenied):
            pass
    return names


def _kill_and_check(proc, descendants, segments):
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=5)
    t0 = time.monotonic()
    while _alive(descendants) and time.monotonic() - t0 < 2.0:
        time.sleep(0.02)
    left = _alive(descendants)
    assert not left, f"left running 2 s after the kill: {[(p.pid, p.name(), p.cmdline()[-3:]) for p in left]}"
    while any(Path(s).exists() for s in segments) and time.monotonic() - t0 < 2.0:
        time.sleep(0.02)
    assert not [s for s in segments if Path(s).exists()], "shared memory left in /dev/shm"


def test_a_bench_sensor_process_ends_on_sigterm_and_a_killed_bench_leaves_nothing(tmp_path):
    ports = tmp_path / "ports.json"
    p = subprocess.Popen([sys.executable, "-m", "comanip.cli", "bench", "--ports-file", str(ports)],
                         stdout=subprocess.DEVNULL)
    try:
        _wait_for(ports.exists, 30, "the ports file")
        bench = psutil.Process(p.pid)
        sensors = _wait_for(lambda: [c for c in bench.children(recursive=True)
                                     if "resource_tracker" not in " ".join(c.cmdline())][:2] or None, 5,
                            "two sensor processes")
        assert len(sensors) == 2
        segments = _segments(sensors)
        assert len(segments) == 1
        sensors[0].send_signal(signal.SIGTERM)     # a sensor box alone, asked to end: it ends
        _wait_for(lambda: not _alive(sensors[:1]), 2.0, "the sensor process to end on SIGTERM")
        _kill_and_check(p, bench.children(recursive=True), segments)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()


def test_a_killed_demo_leaves_no_bench_and_no_agent(tmp_path):
    p = subprocess.Popen([sys.executable, "-m", "comanip.cli", "demo", "--processes", "--json", "--no-figure",
                          "--timeout", "60", "--out", str(tmp_path)], stdout=subprocess.DEVNULL)
    try:
        log = tmp_path / "leader.jsonl"
        _wait_for(lambda: log.exists() and '"step"' in log.read_text(), 60, "the leader's first cycle")
        kids = psutil.Process(p.pid).children(recursive=True)
        names = [" ".join(c.cmdline()) for c in kids]
        assert sum(" bench " in n for n in names) == 3 and sum(" agent " in n for n in names) == 2
        segments = _segments(kids)
        assert len(segments) == 1       # the bench and its two sensor boxes (forks: the same command line)
        _kill_and_check(p, kids, segments)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    end = [json.loads(line) for line in (tmp_path / "leader.jsonl").read_text().splitlines()][-1]
    assert end["event"] == "end" and end["reason"] != "done"       # it stopped because the demo was gone
