"""Golden episodes: today's behaviour, frozen (tests/golden/README.md says what and how).

Every case of ``tests/golden/index.json`` (a shipped scenario x method x guard x seed, or
one of the guarded evaluation's random episodes with faults) is run again with the same
arguments, and every logged signal of every step must equal the frozen one to 1e-9
(``rtol`` and ``atol``, um, mN, rad; NaN where it was NaN), the text columns exactly,
with the same number of steps; the metrics the same way, the fault events and the
guard's reason exactly. A case that raised when it was frozen must raise the same error
after the same logged steps.

The second test runs the cases :func:`comanip.batch.run_batch` covers (:func:`batch_covers`)
through it and compares them to the same golden data.

A column or a metric that did not exist when the files were made is not checked (a new
signal is not a changed one); one that is missing now fails.
"""

from __future__ import annotations

import functools
import io
import json
import lzma
from pathlib import Path

import numpy as np
import pytest

from comanip.batch import run_batch
from comanip.episode import run_episode
from comanip.evaluate import random_scenario
from comanip.scenarios import load_scenario

pytestmark = pytest.mark.slow

GOLDEN = Path(__file__).resolve().parent / "golden"
RTOL = ATOL = 1e-9
# The batch must log at least these (the batch test must not become vacuous).
BATCH_CORE_COLUMNS = {"x_a", "x_b", "force_b", "force_b_meas", "force_a_meas", "step_a", "step_b",
                      "force_norm", "leader_mode", "follower_mode"}
BATCH_CORE_METRICS = {"peak_force_mN", "steps", "done_step", "final_force_error_mN", "success"}


def _index() -> list[tuple[str, str, dict]]:
    """(file, case, key) of every golden case, from index.json alone (nothing is run or decompressed)."""
    index = json.loads((GOLDEN / "index.json").read_text())
    return [(fname, name, key) for fname, entry in sorted(index["files"].items())
            for name, key in entry["cases"].items()]


CASES = _index()


def _id(case) -> str:
    fname, name, _ = case
    return f"{fname.removesuffix('.npz.xz')}/{name}"


@functools.lru_cache(maxsize=None)     # every file once (82 MB of arrays): both tests read each file
def _group(fname: str) -> dict[str, np.ndarray]:
    """A golden file's arrays (xz-compressed uncompressed .npz; nothing is unpickled), checked
    against index.json as they are read: the file's own ``__index__`` must be the entry the
    cases were drawn from."""
    data = lzma.decompress((GOLDEN / fname).read_bytes())
    with np.load(io.BytesIO(data), allow_pickle=False) as z:
        arrays = {name: z[name] for name in z.files}
    entry = json.loads((GOLDEN / "index.json").read_text())["files"][fname]
    assert json.loads(str(arrays["__index__"])) == entry, f"{fname}: its __index__ differs from index.json"
    return arrays


def _scenario(key: dict):
    """The case's scenario, rebuilt from its key: (scenario, fault kind or None)."""
    if key["kind"] == "evaluate":
        return random_scenario(**key["evaluate"])
    return load_scenario(key["scenario"]), None


def _seed_kwargs(key: dict) -> dict:
    # evaluate.run_one passes no seed: the random scenario's own bench seed.
    return {} if key["kind"] == "evaluate" else {"seed": key["seed"]}


def _rows_to_log(rows: list[dict]) -> dict[str, np.ndarray]:
    """``on_step``'s rows as run_episode's log (for a case that raises before it returns one):
    the recorder's own function, so that both read the rows alike."""
    return _recorder().rows_to_log(rows)


@functools.lru_cache(maxsize=1)
def _recorder():
    import importlib.util
    spec = importlib.util.spec_from_file_location("make_golden", GOLDEN / "make_golden.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _first_bad(new: np.ndarray, old: np.ndarray) -> int | None:
    """The first step (row) at which ``new`` and ``old`` differ beyond the tolerance, over their common steps."""
    n = min(len(new), len(old))
    a, b = new[:n], old[:n]
    if old.dtype.kind in "UO":
        bad = np.asarray([str(x) != str(y) for x, y in zip(a, b)], bool)
    else:
        a = np.asarray(a, float)
        if a.shape[1:] != b.shape[1:]:
            return 0
        bad = ~np.isclose(a, b, rtol=RTOL, atol=ATOL, equal_nan=True)
        bad = bad.reshape(n, -1).any(axis=1)
    k = np.flatnonzero(bad)
    return int(k[0]) if k.size else None


def _show(v) -> str:
    return repr(np.asarray(v).tolist())              # floats in full (shortest round-trip) precision


def compare_log(where: str, new_log: dict[str, np.ndarray], old: dict[str, np.ndarray],
                columns: list[str], n_steps: int, new_steps: int) -> None:
    """Every golden column of ``old`` (``<column>`` -> array) against ``new_log``; fails naming the
    case, the earliest differing step and the columns that differ there."""
    missing = [c for c in columns if c not in new_log]
    assert not missing, f"{where}: columns no longer logged: {missing}"
    first = {}
    for col in columns:
        k = _first_bad(np.asarray(new_log[col]), old[col])
        if k is not None:
            first[col] = k
    if first:
        k = min(first.values())
        cols = sorted(c for c, s in first.items() if s == k)
        detail = "; ".join(f"{c}: now {_show(new_log[c][k])}, golden {_show(old[c][k])}" for c in cols[:4])
        later = sorted((s, c) for c, s in first.items() if s > k)
        msg = (f"{where}: first differs at step {k} (of {n_steps}; follower mode "
               f"{old['follower_mode'][k] if 'follower_mode' in old else '?'}), in {', '.join(cols)}: {detail}"
               + (f"; later: {', '.join(f'{c}@{s}' for s, c in later[:6])}" if later else ""))
        col = cols[0]
        m = min(len(new_log[col]), len(old[col]))
        if old[col].dtype.kind in "UO":
            assert [str(x) for x in new_log[col][:m]] == old[col][:m].tolist(), msg
        else:
            np.testing.assert_allclose(np.asarray(new_log[col][:m], float), old[col][:m], rtol=RTOL, atol=ATOL,
                                       equal_nan=True, err_msg=msg)
        raise AssertionError(msg)                                       # pragma: no cover
    assert new_steps == n_steps, (f"{where}: {new_steps} steps, golden {n_steps} "
                                  f"(every signal agrees over the first {min(new_steps, n_steps)})")
    # No column differs over the common steps (``_first_bad``, numpy's isclose: the tolerance as
    # stated), and each has as many rows as the golden one.
    for col in columns:
        assert len(new_log[col]) == len(old[col]), f"{where}/{col}: {len(new_log[col])} rows, golden {len(old[col])}"


def compare_metrics(where: str, new: dict, old: dict) -> None:
    """The golden metrics (all of them must still exist) to the tolerance, NaN where NaN."""
    missing = sorted(set(old) - set(new))
    assert not missing, f"{where}: metrics no longer computed: {missing}"
    for name, want in old.items():
        np.testing.assert_allclose(float(new[name]), want, rtol=RTOL, atol=ATOL, equal_nan=True,
                                   err_msg=f"{where}: metric {name}")


def _golden(fname: str, name: str, key: dict):
    arrays = _group(fname)
    old = {c: arrays[f"{name}/{c}"] for c in key["columns"]}
    metrics = json.loads(str(arrays[f"{name}/metrics"])) if f"{name}/metrics" in arrays else None
    extras = json.loads(str(arrays[f"{name}/extras"])) if f"{name}/extras" in arrays else None
    return old, metrics, extras


def _plain_python(cases):
    """The cases also run as plain Python (``NUMBA_DISABLE_JIT=1 python -m pytest -m plain_python``,
    the README's second test command): the paper scenario's, seed 0."""
    return [pytest.param(c, marks=pytest.mark.plain_python) if c[0] == "paper.npz.xz" and c[2].get("seed") == 0
            else c for c in cases]


@pytest.mark.parametrize("case", _plain_python(CASES), ids=_id)
def test_episode_reproduces_golden(case):
    fname, name, key = case
    where = _id(case)
    old, metrics, extras = _golden(fname, name, key)
    scenario, kind = _scenario(key)
    assert kind == key.get("fault"), f"{where}: random_scenario draws fault {kind!r}, golden {key.get('fault')!r}"
    assert scenario.name == key["scenario_name"], where
    rows = []
    # A case that raised is run row by row (on_step), to compare the steps before the error;
    # the others in one call (the rows would be the log's, one kernel call each).
    watch = {"on_step": lambda k, row: rows.append(row)} if "error" in key else {}
    try:
        result = run_episode(scenario, key["method"], guard=key["guard"], **watch, **_seed_kwargs(key))
    except Exception as exc:
        if "error" not in key:
            raise AssertionError(f"{where}: raised {type(exc).__name__}: {exc} after {len(rows)} steps; "
                                 f"golden: finished in {key['n_steps']} steps") from exc
        compare_log(where, _rows_to_log(rows), old, key["columns"], key["n_steps"], len(rows))
        assert {"type": type(exc).__name__, "message": str(exc)} == key["error"], f"{where}: another error"
        return
    assert "error" not in key, (f"{where}: finished in {result.n_steps} steps; golden raised "
                                f"{key['error']['type']}: {key['error']['message']} after {key['n_steps']} steps")
    compare_log(where, result.log, old, key["columns"], key["n_steps"], result.n_steps)
    compare_metrics(where, result.metrics, metrics)
    if "fault_events" in extras:
        events = [[int(k), str(what)] for k, what in result.extras.get("fault_events", [])]
        assert events == extras["fault_events"], f"{where}: fault events"
    if "guard_reason" in extras:
        assert result.extras.get("guard_reason") == extras["guard_reason"], f"{where}: guard reason"


def batch_covers(key: dict) -> bool:
    """Whether :func:`test_batch_reproduces_golden` runs this case through ``run_batch``: every
    case (each batched episode is run_episode's compiled loop), guards and faults included."""
    return True


BATCH_CASES = [case for case in CASES if batch_covers(case[2])]


def _batches(cases):
    """The batch test's groups: a golden file's cases of one method and one guard setting, run
    as one ``run_batch`` (each case's scenario and seed an episode of it); the paper file's
    groups also run as plain Python."""
    groups: dict = {}
    for case in cases:
        fname, _, key = case
        groups.setdefault((fname, key["method"], key["guard"]), []).append(case)
    out = []
    for (fname, method, guard), members in groups.items():
        label = f"{fname.removesuffix('.npz.xz')}/{method}-{'guard' if guard else 'noguard'}"
        marks = (pytest.mark.plain_python,) if fname == "paper.npz.xz" else ()
        out.append(pytest.param(members, id=label, marks=marks))
    return out


@pytest.mark.parametrize("cases", _batches(BATCH_CASES))
def test_batch_reproduces_golden(cases):
    """Every case through ``run_batch``: the cases of one file, method and guard setting as one
    batch (on threads); a case that raised raises in the batch too."""
    runnable = []
    for case in cases:
        fname, name, key = case
        scenario, _ = _scenario(key)
        seeds = [key["seed"]] if "seed" in key else None      # None: the scenario's own (evaluate.run_one's)
        if "error" in key:                                      # the batch refuses the reading too
            where = f"batch {_id(case)}"
            with pytest.raises(Exception) as raised:
                run_batch([scenario], key["method"], seeds=seeds, keep_log=True, guard=key["guard"])
            assert type(raised.value).__name__ == key["error"]["type"], where
            assert str(raised.value) == key["error"]["message"], where
        else:
            runnable.append((case, scenario, key.get("seed", scenario.seed)))
    if not runnable:
        return
    key0 = runnable[0][0][2]
    res = run_batch([r[1] for r in runnable], key0["method"], seeds=[r[2] for r in runnable], keep_log=True,
                    guard=key0["guard"])
    for i, (case, _, _) in enumerate(runnable):
        fname, name, key = case
        where = f"batch {_id(case)}"
        old, metrics, _ = _golden(fname, name, key)
        log = res.episode_log(i)
        common = [c for c in key["columns"] if c in log]
        assert BATCH_CORE_COLUMNS <= set(common), f"{where}: the batch no longer logs {BATCH_CORE_COLUMNS - set(common)}"
        compare_log(where, log, old, common, key["n_steps"], int(res.n_steps[i]))
        got = res.episode_metrics(i)
        shared = {k: v for k, v in metrics.items() if k in got}
        assert BATCH_CORE_METRICS <= set(shared), f"{where}: the batch no longer computes {BATCH_CORE_METRICS - set(shared)}"
        compare_metrics(where, got, shared)


def test_the_golden_cases_are_all_there():
    """The index covers every shipped scenario x method x guard x seed and the evaluation's
    36 episodes, each of its files is there, and the batch test covers some cases. (That each
    file agrees with the index is checked as the cases read it, in ``_group``: reading every
    file again here took 3.4 s.)"""
    from comanip.scenarios import scenario_names
    keys = [key for _, _, key in CASES]
    shipped = {(k["scenario"], k["method"], k["guard"], k["seed"]) for k in keys if k["kind"] == "scenario"}
    want = {(s, m, g, seed) for s in scenario_names() for m in ("proposed", "comparative", "robust")
            for g in (False, True) for seed in (0, 1, 2)}
    assert want <= shipped, (f"not frozen: {sorted(want - shipped)[:5]} (a new scenario: record it with "
                             "tests/golden/make_golden.py --only <name>, see tests/golden/README.md)")
    assert sum(k["kind"] == "evaluate" for k in keys) == 36
    assert len(BATCH_CASES) > 0
    index = json.loads((GOLDEN / "index.json").read_text())
    on_disk = {p.name for p in GOLDEN.glob("*.npz.xz")}
    assert set(index["files"]) == on_disk, f"index.json and tests/golden/ differ: {set(index['files']) ^ on_disk}"
