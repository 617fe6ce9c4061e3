"""`comanip evaluate` killed at any instant keeps every finished episode, and resumes to the full count.

The kills are real SIGKILLs of a `comanip evaluate` process, sent by a hook in that process:
right after it has appended its k-th line to the log (not a poll from outside: the episodes
of a chunk are written within a few milliseconds, and a late kill could let the run finish),
and in the middle of the rewrite of a log with a cut last line (the moment the rewrite opens
its file for writing).
"""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys

import pytest

from comanip.cli import main
from comanip.evaluate import evaluate, read_episodes

EPISODES, METHODS = 5, "comparative,robust"
TOTAL = EPISODES * 2

#: Runs the CLI, but SIGKILLs itself just after anything opened a file named like the log for
#: writing ("w", which empties it: a rewrite; appending is "a"). Old code rewrote the log itself.
KILL_ON_REWRITE = r"""
import builtins, io, os, signal, sys
_open = io.open
def _open_or_die(file, mode="r", *args, **kwargs):
    fh = _open(file, mode, *args, **kwargs)
    if "w" in mode and "episodes.jsonl" in str(file):
        os.kill(os.getpid(), signal.SIGKILL)
    return fh
io.open = builtins.open = _open_or_die
from comanip.cli import main
sys.exit(main(sys.argv[1:]))
"""


#: Runs the CLI, but SIGKILLs itself right after the ``COMANIP_KILL_AFTER_LINES``-th line it
#: appends to the log has reached the file.
KILL_AFTER_LINES = r"""
import builtins, io, os, signal, sys
_open, _left = io.open, int(os.environ["COMANIP_KILL_AFTER_LINES"])
class _Killing:
    def __init__(self, fh):
        self._fh = fh
    def __enter__(self):
        return self
    def __exit__(self, *exc):
        return self._fh.__exit__(*exc)
    def __getattr__(self, name):
        return getattr(self._fh, name)
    def write(self, text):
        global _left
        n = self._fh.write(text)
        _left -= text.count("\n")
        if _left <= 0:
            self._fh.flush()
            os.kill(os.getpid(), signal.SIGKILL)
        return n
def _open_counting(file, mode="r", *args, **kwargs):
    fh = _open(file, mode, *args, **kwargs)
    return _Killing(fh) if "a" in mode and "episodes.jsonl" in str(file) else fh
io.open = builtins.open = _open_counting
from comanip.cli import main
sys.exit(main(sys.argv[1:]))
"""


def _cmd(out, *extra, hook=False, kill_after=False):
    head = [sys.executable, "-m", "comanip.cli"]
    if hook:
        head = [sys.executable, "-c", KILL_ON_REWRITE]
    elif kill_after:
        head = [sys.executable, "-c", KILL_AFTER_LINES]
    return [*head, "evaluate", "--episodes", str(EPISODES), "--noise", "0.5", "--methods", METHODS,
            "--workers", "1", "--out", str(out), *extra]


def _complete_lines(log) -> list[str]:
    """The lines of ``log`` that end with a newline (what a kill cannot have cut)."""
    if not log.exists():
        return []
    text = log.read_bytes().decode()
    return text.split("\n")[:-1]


def _run_and_kill_after(out, log, lines: int, *extra) -> list[str]:
    """Run ``evaluate`` until it has appended ``lines`` more lines to ``log`` and kill it there
    (SIGKILL from within); return the log's complete lines."""
    env = {**os.environ, "COMANIP_KILL_AFTER_LINES": str(lines)}
    proc = subprocess.run(_cmd(out, *extra, kill_after=True), capture_output=True, timeout=120, env=env)
    assert proc.returncode == -signal.SIGKILL, proc.stderr.decode()[-2000:]
    return _complete_lines(log)


def _key(rec):
    return rec["index"], rec["method"], rec["noise_mN"]


def test_sigkilled_evaluate_keeps_every_finished_episode_and_resumes_to_the_full_count(tmp_path, capsys):
    out, log = tmp_path / "ev", tmp_path / "ev" / "episodes.jsonl"
    first = _run_and_kill_after(out, log, 2)
    assert len(first) == 2 and all(json.loads(x) for x in first)
    second = _run_and_kill_after(out, log, 3, "--resume")
    assert second[:len(first)] == first                   # appended to, never rewritten
    assert len(second) == 5 < TOTAL
    # a line cut by a kill, then a resume killed while it rewrites the log without it
    with log.open("a") as fh:
        fh.write(second[-1][:25])
    hooked = subprocess.run(_cmd(out, "--resume", hook=True), capture_output=True, timeout=60)
    assert hooked.returncode == -signal.SIGKILL, hooked.stderr.decode()[-2000:]
    assert _complete_lines(log) == second                  # the old log, whole
    assert main(_cmd(out, "--resume")[3:]) == 0            # the last resume, in this process
    final = [json.loads(x) for x in _complete_lines(log)]
    assert log.read_bytes().endswith(b"\n")
    assert len(final) == TOTAL and len({_key(r) for r in final}) == TOTAL    # every episode, once
    by_key = {_key(r): r for r in final}
    for line in second:                                    # what finished before a kill is kept as it was
        rec = json.loads(line)
        assert by_key[_key(rec)] == rec
    assert json.loads((out / "summary.json").read_text())[0]["episodes"] == EPISODES


def test_read_episodes_drops_a_cut_last_line_and_keeps_every_whole_one(tmp_path):
    recs = [{"index": i, "method": "paper", "noise_mN": 0.5, "success": 1.0} for i in range(3)]
    lines = [json.dumps(r) for r in recs]
    log = tmp_path / "episodes.jsonl"
    for cut in range(1, len(lines[2])):                    # the last line cut anywhere
        log.write_text(lines[0] + "\n" + lines[1] + "\n" + lines[2][:cut])
        assert read_episodes(log) == (recs[:2], 1)
    log.write_text("\n".join(lines))                       # whole, only its newline missing
    assert read_episodes(log) == (recs, 0)
    log.write_bytes((lines[0] + "\n").encode() + b"\0" * 40 + b"\n" + (lines[0] + "\n" + lines[1] + "\n").encode())
    assert read_episodes(log) == (recs[:2], 2)             # NUL bytes of a crash, and a repeat
    log.write_bytes(b'{"index": 0, "method": "pa\xc3')      # cut inside a UTF-8 character
    assert read_episodes(log) == ([], 1)
    assert read_episodes(tmp_path / "none.jsonl") == ([], 0)


def _args(out, *extra):
    return ["evaluate", "--episodes", "1", "--noise", "0.5", "--methods", "comparative", "--workers", "1",
            "--out", str(out), *extra]


@pytest.mark.parametrize("config", ['{"seed": 0, "gua', "", "[1, 2]", '\0\0\0'])
def test_a_cut_or_invalid_config_gives_one_line(tmp_path, capsys, config):
    (tmp_path / "episodes.jsonl").write_text('{"index": 0, "method": "comparative", "noise_mN": 0.5}\n')
    (tmp_path / "config.json").write_text(config)
    assert main(_args(tmp_path, "--resume")) == 2
    err = capsys.readouterr().err
    assert err.startswith("comanip: --resume:") and "config.json" in err and err.count("\n") == 1


def test_a_run_without_resume_keeps_the_results_there(tmp_path, capsys):
    assert main(_args(tmp_path)) == 0
    log = (tmp_path / "episodes.jsonl").read_bytes()
    capsys.readouterr()
    assert main(_args(tmp_path, "--seed", "3")) == 2
    err = capsys.readouterr().err
    assert "--resume" in err and "--out" in err and err.count("\n") == 1
    assert (tmp_path / "episodes.jsonl").read_bytes() == log
    assert main(_args(tmp_path, "--seed", "3", "--overwrite")) == 0       # asked for: replaced
    recs, _ = read_episodes(tmp_path / "episodes.jsonl")
    assert len(recs) == 1 and (tmp_path / "episodes.jsonl").read_bytes() != log
    assert json.loads((tmp_path / "config.json").read_text())["seed"] == 3


def test_a_failed_summary_write_leaves_the_old_summary_whole(tmp_path, monkeypatch):
    evaluate(episodes=1, noise=(0.5,), methods=("comparative",), out=tmp_path, workers=1, progress=False)
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir()}

    def full_disk(self, rows):
        raise OSError(28, "No space left on device")
    monkeypatch.setattr(csv.DictWriter, "writerows", full_disk)
    with pytest.raises(OSError):
        evaluate(episodes=1, noise=(0.5,), methods=("comparative",), out=tmp_path, workers=1, progress=False,
                 resume=True)
    assert {p.name: p.read_bytes() for p in tmp_path.iterdir()} == before   # no half file, no temporary left
