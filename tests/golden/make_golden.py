"""Record the golden episodes that tests/test_golden.py reproduces (see README.md here).

Every shipped scenario x method (proposed, comparative, robust) x guard (off, on) x seed
(0, 1, 2), and the guarded evaluation's random episodes with mild faults
(``comanip.evaluate.random_scenario(seed=0, index=i, noise_mN=n, quantum_mN=7.8125,
faults="mild")``, i = 0..5, n = 0.05, 0.5, 2 mN, methods robust and proposed, run as
``evaluate.run_one`` runs them). For each episode: every column of ``result.log``
(float64 kept exactly; the text columns as unicode arrays), ``result.metrics``, the
JSON-able ``result.extras`` (fault events, guard reason) and the case's key. An episode
that raises today (an unguarded planner refusing a missing reading) is frozen as its error
(type and message, in the key) and the log of the steps before it (``on_step``'s rows).

One file per group, ``<scenario>.npz.xz`` and ``evaluate-mild-n<noise>.npz.xz``: an uncompressed
``.npz`` (``np.savez``: the float64 bytes as they are) compressed with xz (``lzma``), which
is about 20 % smaller than ``np.savez_compressed`` here (``xz -dc f.npz.xz > f.npz`` gives a
plain .npz). Members: ``__index__`` (JSON: format, group, the commit and path of the comanip
that made it, and ``cases``: case name -> key), and per case ``<case>/<column>``,
``<case>/metrics``, ``<case>/extras`` (JSON strings; none for a case that raised). Case
names: ``<method>-<guard|noguard>-<seed>``, and ``<method>-guard-i<index>-n<noise>`` for the
evaluation's episodes. Nothing is pickled. ``index.json`` holds every file's ``__index__``,
so that the test collects its cases without decompressing anything.

Generate from a pristine checkout of the commit being frozen, not a working tree:

    git -C /work/main worktree add /tmp/golden-base <commit>
    PYTHONPATH=/tmp/golden-base/src python tests/golden/make_golden.py

``--check`` writes nothing: it prints the files' sizes, cases and steps.
"""

from __future__ import annotations

import argparse
import io
import json
import lzma
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
FORMAT = 1
SUFFIX = ".npz.xz"
INDEX = "index.json"
METHODS = ("proposed", "comparative", "robust")
GUARDS = (False, True)
SEEDS = (0, 1, 2)
#: The guarded evaluation with faults (evaluate.run_one): seed, indices, noise levels, methods.
EVAL_SEED = 0
EVAL_INDICES = range(6)
EVAL_NOISE = (0.05, 0.5, 2.0)
EVAL_QUANTUM = 7.8125
EVAL_FAULTS = "mild"
EVAL_METHODS = ("robust", "proposed")
EVAL_GROUP = "evaluate-mild"


def case_name(key: dict) -> str:
    guard = "guard" if key["guard"] else "noguard"
    if key["kind"] == "evaluate":
        ev = key["evaluate"]
        return f"{key['method']}-{guard}-i{ev['index']}-n{ev['noise_mN']:g}"
    return f"{key['method']}-{guard}-{key['seed']}"


def _source() -> dict:
    """Where the imported comanip comes from: its path, and its checkout's commit and state."""
    import comanip
    where = Path(comanip.__file__).resolve().parent
    info = {"comanip_file": str(Path(comanip.__file__).resolve()), "version": comanip.__version__}
    try:
        git = ["git", "-C", str(where)]
        info["commit"] = subprocess.run([*git, "rev-parse", "HEAD"], capture_output=True, text=True,
                                        check=True).stdout.strip()
        dirty = subprocess.run([*git, "status", "--porcelain", "--", "."], capture_output=True, text=True,
                               check=True).stdout.strip()
        info["dirty"] = bool(dirty)
    except (OSError, subprocess.CalledProcessError):
        info["commit"], info["dirty"] = "unknown", None
    return info


def _extras(extras: dict) -> dict:
    """The JSON-able extras: fault events as [step, what] lists, the guard's reason."""
    out = {}
    if "fault_events" in extras:
        out["fault_events"] = [[int(k), str(what)] for k, what in extras["fault_events"]]
    if "guard_reason" in extras:
        out["guard_reason"] = str(extras["guard_reason"])
    return out


def episode_arrays(name: str, run: dict) -> dict[str, np.ndarray]:
    """One episode's members of the group file."""
    arrays = {}
    for column, values in run["log"].items():
        if values.dtype == object:                      # the text columns
            arr = np.asarray([str(v) for v in values], dtype=str)
            if arr.size == 0:
                arr = np.zeros(0, dtype="<U1")
        else:
            arr = np.asarray(values)
            if arr.dtype != np.float64:
                raise TypeError(f"{name}/{column}: dtype {arr.dtype}, expected float64")
        arrays[f"{name}/{column}"] = arr
    if run["metrics"] is not None:
        arrays[f"{name}/metrics"] = np.asarray(json.dumps({k: float(v) for k, v in run["metrics"].items()}))
        arrays[f"{name}/extras"] = np.asarray(json.dumps(_extras(run["extras"])))
    return arrays


#: A scenario's cases in three files, so that a change to one part rewrites only its own: the
#: paper's equations alone (``<scenario>``: proposed and comparative, no guard), the same behind
#: the guard (``<scenario>.guarded``) and the robust pair (``<scenario>.robust``, guard off and on).
SCENARIO_PARTS = {"": (("proposed", "comparative"), (False,)),
                  ".guarded": (("proposed", "comparative"), (True,)),
                  ".robust": (("robust",), GUARDS)}


def groups() -> dict[str, list[dict]]:
    """Group name -> the keys of its cases, in the order they are recorded."""
    from comanip.scenarios import scenario_names
    out = {}
    for scenario in scenario_names():
        for part, (methods, guards) in SCENARIO_PARTS.items():
            out[scenario + part] = [{"kind": "scenario", "scenario": scenario, "method": m, "guard": g, "seed": s}
                                    for m in methods for g in guards for s in SEEDS]
    for n in EVAL_NOISE:            # one file a noise level: each stays below 5 MB
        out[f"{EVAL_GROUP}-n{n:g}"] = [{"kind": "evaluate", "method": m, "guard": True,
                                        "evaluate": {"seed": EVAL_SEED, "index": i, "noise_mN": n,
                                                     "quantum_mN": EVAL_QUANTUM, "faults": EVAL_FAULTS}}
                                       for i in EVAL_INDICES for m in EVAL_METHODS]
    return out


def run_case(key: dict) -> dict:
    """Run one case as the test does: ``{"log", "metrics", "extras", "n_steps", "seed", "fault",
    "error"}``. An episode that raises (a missing reading reaches an unguarded planner, which
    refuses it) is recorded as such: ``error`` (type and message) and the log of the steps made
    before it (from ``on_step``), with no metrics."""
    from comanip.episode import run_episode
    from comanip.scenarios import load_scenario
    kind = None
    if key["kind"] == "evaluate":
        from comanip.evaluate import random_scenario
        scenario, kind = random_scenario(**key["evaluate"])
        kwargs = {}                                     # as evaluate.run_one: the scenario's own seed
    else:
        scenario = load_scenario(key["scenario"])
        kwargs = {"seed": key["seed"]}
    rows = []
    try:
        result = run_episode(scenario, key["method"], guard=key["guard"],
                             on_step=lambda k, row: rows.append(row), **kwargs)
    except Exception as exc:                             # frozen too: the same error, after the same steps
        return {"log": rows_to_log(rows), "metrics": None, "extras": None, "n_steps": len(rows),
                "seed": None, "fault": kind, "scenario": scenario.name,
                "error": {"type": type(exc).__name__, "message": str(exc)}}
    return {"log": result.log, "metrics": result.metrics, "extras": result.extras, "n_steps": result.n_steps,
            "seed": result.seed, "fault": kind, "scenario": result.scenario.name, "error": None}


def rows_to_log(rows: list[dict]) -> dict[str, np.ndarray]:
    """The rows ``on_step`` was given, as run_episode's log (vectors n x 3, text as objects)."""
    if not rows:
        return {}
    log = {}
    for name, first in rows[0].items():
        values = [row[name] for row in rows]
        if isinstance(first, str):
            log[name] = np.asarray(values, dtype=object)
        elif np.ndim(first) == 1:
            log[name] = np.asarray(values, float).reshape(-1, 3)
        else:
            log[name] = np.asarray(values, float)
    return log


def encode(arrays: dict[str, np.ndarray]) -> bytes:
    """A group file's bytes: an uncompressed .npz of ``arrays`` (float64 bytes as they are), xz-compressed.

    The zip members carry a fixed date, so the same arrays give the same bytes: regenerating
    a group whose episodes did not change leaves its file as it was.
    """
    import zipfile
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_STORED, allowZip64=True) as zf:
        for name, arr in arrays.items():
            info = zipfile.ZipInfo(f"{name}.npy", date_time=(1980, 1, 1, 0, 0, 0))
            with zf.open(info, "w", force_zip64=True) as fh:
                np.lib.format.write_array(fh, np.asanyarray(arr), allow_pickle=False)
    return lzma.compress(buf.getvalue(), preset=9 | lzma.PRESET_EXTREME)


def decode(data: bytes) -> dict[str, np.ndarray]:
    """The arrays of a group file (:func:`encode`'s inverse; nothing is unpickled)."""
    with np.load(io.BytesIO(lzma.decompress(data)), allow_pickle=False) as z:
        return {name: z[name] for name in z.files}


def _write_bytes(path: Path, data: bytes) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(data)
    tmp.replace(path)


def _identity(key: dict) -> str:
    """What a case is, whatever file holds it: its kind, scenario or evaluation, method, guard, seed."""
    return json.dumps({k: key.get(k) for k in ("kind", "scenario", "evaluate", "method", "guard", "seed")},
                      sort_keys=True)


class Frozen:
    """The golden cases already in a folder (by :func:`_identity`), to keep the ones that still hold."""

    def __init__(self, folder: Path):
        index_path = folder / INDEX
        self.where: dict[str, tuple[str, str, dict, dict]] = {}
        self.files: dict[str, bytes] = {}      # read now: the new files replace them as they are made
        if index_path.exists():
            for fname, entry in json.loads(index_path.read_text())["files"].items():
                if not (folder / fname).exists():
                    continue
                self.files[fname] = (folder / fname).read_bytes()
                kept = {name: ks["source"] for ks in _kept_list(entry) for name in ks["cases"]}
                for name, key in entry["cases"].items():
                    self.where[_identity(key)] = (fname, name, key, kept.get(name, entry["source"]))
        self._cache: tuple[str, dict] | None = None

    def _arrays(self, fname: str) -> dict[str, np.ndarray]:
        if self._cache is None or self._cache[0] != fname:
            self._cache = (fname, decode(self.files[fname]))
        return self._cache[1]

    def unchanged(self, fname: str, cases: dict):
        """``(entry, bytes)`` of the frozen file ``fname`` when it holds exactly ``cases`` (the
        keys as kept; call it only when every case of the group was kept, :meth:`holds`), so
        that a group none of whose cases changed is left byte for byte."""
        if fname not in self.files:
            return None
        entry = json.loads(str(decode(self.files[fname])["__index__"]))
        return (entry, self.files[fname]) if entry["cases"] == cases else None

    def holds(self, key: dict, name: str, new: dict[str, np.ndarray], new_key: dict):
        """``(arrays, key, source)`` of the frozen case when ``new`` (its arrays, as
        :func:`episode_arrays` gives them, named ``name``) reproduces it as the test requires
        (every value the frozen case logged to 1e-9, NaN where NaN, text and JSON exactly, the
        same steps and error; columns and metrics newer than it are not compared); else None."""
        found = self.where.get(_identity(key))
        if found is None:
            return None
        fname, old_name, old_key, source = found
        if (old_key.get("n_steps"), old_key.get("error")) != (new_key.get("n_steps"), new_key.get("error")):
            return None
        arrays = self._arrays(fname)
        old = {m[len(old_name) + 1:]: a for m, a in arrays.items() if m.startswith(old_name + "/")}
        fresh = {m[len(name) + 1:]: a for m, a in new.items()}
        # As the test: a column or a metric the frozen case lacks (newer than it) is not compared.
        if not old.keys() <= fresh.keys():
            return None
        for member, b in old.items():
            a = fresh[member]
            if a.dtype.kind in "US" or member in ("metrics", "extras"):
                if member == "metrics":
                    ma, mb = json.loads(str(a)), json.loads(str(b))
                    if not mb.keys() <= ma.keys() or not all(
                            np.isclose(ma[k], mb[k], rtol=1e-9, atol=1e-9, equal_nan=True) for k in mb):
                        return None
                elif not np.array_equal(a, b):
                    return None
            elif a.shape != b.shape or not np.allclose(a, b, rtol=1e-9, atol=1e-9, equal_nan=True):
                return None
        renamed = {f"{name}/{m}": a for m, a in old.items()}
        return renamed, old_key, source


def _kept_list(entry: dict) -> list[dict]:
    """An index entry's kept cases as a list of ``{"source", "cases"}`` (one dict in older files)."""
    kept = entry.get("kept")
    if not kept:
        return []
    return kept if isinstance(kept, list) else [kept]


def make(out: Path, only: list[str] | None = None, keep: bool = False) -> int:
    source = _source()
    print(f"comanip: {source['comanip_file']} (commit {source.get('commit')}, dirty {source.get('dirty')})")
    if source.get("dirty"):
        print("WARNING: the imported comanip's checkout has local changes; golden files must come "
              "from a pristine commit", file=sys.stderr)
    all_groups = groups()
    unknown = sorted(set(only or ()) - set(all_groups))
    if unknown:
        print(f"unknown groups: {', '.join(unknown)} (known: {', '.join(all_groups)})", file=sys.stderr)
        return 2
    out.mkdir(parents=True, exist_ok=True)
    index_path = out / INDEX
    index = json.loads(index_path.read_text()) if only and index_path.exists() else {"format": FORMAT, "files": {}}
    frozen = Frozen(out) if keep else None
    on_disk = json.loads(index_path.read_text())["files"] if index_path.exists() else {}
    # A full run replaces the files of an earlier layout (their cases are in the new files).
    stale = set() if only else set(on_disk) - {f"{g}{SUFFIX}" for g in all_groups}
    sizes = {"raw": 0, "npz": 0, "xz": 0}
    t0 = time.time()
    for group, keys in all_groups.items():
        if only and group not in only:
            continue
        arrays, cases, steps, errors = {}, {}, 0, 0
        kept: dict[str, dict] = {}                 # the source's JSON -> {"source", "cases"}
        held_all = frozen is not None
        t = time.time()
        for key in keys:
            run = run_case(key)
            name = case_name(key)
            if name in cases:
                raise RuntimeError(f"{group}: two cases named {name}")
            plain = key
            key = dict(key, n_steps=int(run["n_steps"]), scenario_name=run["scenario"],
                       columns=sorted(run["log"]))
            if run["seed"] is not None:
                key["result_seed"] = int(run["seed"])
            if run["fault"] is not None:
                key["fault"] = run["fault"]
            if run["error"] is not None:
                key["error"] = run["error"]
                errors += 1
            new = episode_arrays(name, run)
            held = frozen.holds(plain, name, new, key) if frozen else None
            held_all = held_all and held is not None
            if held is not None and held[2] != source:       # the frozen case still holds: keep it
                new, key, old_source = held
                slot = kept.setdefault(json.dumps(old_source, sort_keys=True), {"source": old_source, "cases": []})
                slot["cases"].append(name)
            cases[name] = key
            arrays.update(new)
            steps += run["n_steps"]
        entry = {"format": FORMAT, "group": group, "source": source, "cases": cases}
        if kept:
            entry["kept"] = sorted(kept.values(), key=lambda k: json.dumps(k, sort_keys=True))
        path = out / f"{group}{SUFFIX}"
        same = frozen.unchanged(path.name, cases) if held_all else None
        if same is not None:                 # every case kept from this very file: it stays as it is
            entry, data = same
            _write_bytes(path, data)
            index["files"][path.name] = entry
            print(f"{path.name:31s} {len(cases):3d} cases {steps:7d} steps  unchanged", flush=True)
            continue
        arrays = {"__index__": np.asarray(json.dumps(entry, sort_keys=True)), **arrays}
        data = encode(arrays)
        if decode(data).keys() != arrays.keys():                       # pragma: no cover
            raise RuntimeError(f"{group}: the encoded file does not read back")
        _write_bytes(path, data)
        index["files"][path.name] = entry
        zbuf = io.BytesIO()
        np.savez_compressed(zbuf, **arrays)                             # measured only, for comparison
        raw = sum(a.nbytes for a in arrays.values())
        for k, v in (("raw", raw), ("npz", zbuf.tell()), ("xz", len(data))):
            sizes[k] += v
        print(f"{path.name:31s} {len(cases):3d} cases {steps:7d} steps  raw {raw / 1e6:6.2f} MB  "
              f"npz {zbuf.tell() / 1e6:5.2f} MB  xz {len(data) / 1e6:5.2f} MB  ({time.time() - t:.1f} s)"
              + (f"  {errors} raised" if errors else "")
              + "".join(f"; {len(k['cases'])} kept from {k['source'].get('commit', '?')[:12]}"
                        for k in entry.get("kept", [])),
              flush=True)
    index["files"] = dict(sorted(index["files"].items()))
    _write_bytes(index_path, (json.dumps(index, indent=1, sort_keys=True) + "\n").encode())
    for name in stale:
        if (out / name).exists():
            (out / name).unlink()
            print(f"removed {name} (an earlier layout's file)")
    print(f"total: raw {sizes['raw'] / 1e6:.2f} MB, as np.savez_compressed {sizes['npz'] / 1e6:.2f} MB, "
          f"written (xz) {sizes['xz'] / 1e6:.2f} MB, in {time.time() - t0:.0f} s; index {index_path}")
    return 0


def check(out: Path) -> int:
    """Print each file's size, cases and steps; 1 if a file and the index disagree."""
    index_path = out / INDEX
    if not index_path.exists():
        print(f"no {INDEX} in {out}")
        return 1
    index = json.loads(index_path.read_text())
    total, bad = index_path.stat().st_size, 0
    files = sorted({*index["files"], *(p.name for p in out.glob(f"*{SUFFIX}"))})
    for name in files:
        path = out / name
        if name not in index["files"] or not path.exists():
            print(f"{name}: {'not in the index' if path.exists() else 'missing'}")
            bad += 1
            continue
        entry = json.loads(str(decode(path.read_bytes())["__index__"]))
        cases = entry["cases"]
        steps = sum(k["n_steps"] for k in cases.values())
        size = path.stat().st_size
        total += size
        same = entry == index["files"][name]
        bad += not same
        print(f"{name:31s} {len(cases):3d} cases {steps:7d} steps  {size / 1e6:6.2f} MB  "
              f"from {entry['source'].get('commit', '?')[:12]}" + ("" if same else "  DIFFERS FROM THE INDEX"))
    print(f"total {total / 1e6:.2f} MB ({len(files)} files and {INDEX})")
    return 1 if bad else 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, default=HERE, help="folder of the golden files (default: %(default)s)")
    ap.add_argument("--check", action="store_true", help="write nothing; print the files' sizes and cases")
    ap.add_argument("--only", nargs="+", metavar="GROUP", help="record only these groups (scenario names, "
                                                               f"{EVAL_GROUP}-n<noise>)")
    ap.add_argument("--keep", action="store_true", help="keep every frozen case that the code still reproduces "
                                                         "(to the test's 1e-9) as it was, with its source")
    args = ap.parse_args(argv)
    if args.check:
        return check(args.out)
    return make(args.out, args.only, args.keep)


if __name__ == "__main__":
    sys.exit(main())
