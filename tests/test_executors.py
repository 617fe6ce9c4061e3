"""The executors: a real Dask cluster (scheduler and workers as separate processes) against local processes.

The same batch of episodes, cut into chunks, must give identical metrics on both.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from comanip.batch import run_batch, sweep
from comanip.executors import DaskExecutor, LocalExecutor, SerialExecutor, get_executor

SEEDS = list(range(8))


def _start(args, log):
    return subprocess.Popen([sys.executable, "-m", "dask", *args], stdout=log, stderr=subprocess.STDOUT,
                            start_new_session=True)


def _stop(proc):
    if proc.poll() is None:
        try:
            os.killpg(proc.pid, signal.SIGTERM)
            proc.wait(timeout=10)
        except (ProcessLookupError, subprocess.TimeoutExpired):
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=10)


@pytest.fixture(scope="module")
def dask_cluster(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("dask")
    sched_file = tmp / "scheduler.json"
    log = open(tmp / "cluster.log", "w")
    procs = [_start(["scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
                     "--scheduler-file", str(sched_file)], log)]
    try:
        deadline = time.monotonic() + 30
        while not sched_file.exists() or not sched_file.read_text().strip():
            assert time.monotonic() < deadline, "the Dask scheduler did not start"
            assert procs[0].poll() is None, "the Dask scheduler died"
            time.sleep(0.1)
        address = json.loads(sched_file.read_text())["address"]
        procs.append(_start(["worker", "--scheduler-file", str(sched_file), "--nworkers", "2", "--nthreads", "1",
                             "--no-dashboard", "--memory-limit", "0"], log))
        yield address
    finally:
        for p in reversed(procs):
            _stop(p)
        log.close()


def test_dask_and_local_processes_give_identical_metrics(dask_cluster):
    with get_executor(dask_cluster) as ex:
        assert isinstance(ex, DaskExecutor)
        ex.wait_for_workers(2, timeout_s=30)
        pids = ex.worker_pids()
        assert len(pids) == 2 and os.getpid() not in pids   # separate processes
        remote = sweep("paper", SEEDS, "proposed", executor=ex, chunk=2, max_steps=120, progress=False)
        comparative = sweep("paper", SEEDS, "comparative", executor=ex, chunk=3, max_steps=120, progress=False)
    with LocalExecutor(2) as ex:
        local = sweep("paper", SEEDS, "proposed", executor=ex, chunk=2, max_steps=120, progress=False)
    here = run_batch("paper", "comparative", seeds=SEEDS, max_steps=120).metrics
    for name in local:
        assert np.array_equal(remote[name], local[name], equal_nan=True), name
        assert np.array_equal(comparative[name], here[name], equal_nan=True), name
    assert len(set(local["peak_force_measured_mN"].tolist())) == len(SEEDS)   # the seeds differ


def test_map_yields_every_index_once():
    items = list(range(7))
    for ex in (SerialExecutor(), LocalExecutor(2)):
        with ex:
            got = dict(ex.map(abs, [-i for i in items], progress=False))
        assert got == {i: i for i in items}
