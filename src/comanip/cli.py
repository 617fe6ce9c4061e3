"""The ``comanip`` command: a thin layer over the Python API.

Each subcommand lives in the module that does its work and offers two functions,
``add_arguments(parser)`` and ``run(args) -> int``; this file only lists them.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import os
import select
import sys

from comanip.config import ConfigError
from comanip.planners import PlannerInputError

#: subcommand -> (module, one-line help)
COMMANDS = {
    "paper": ("comanip.commands.paper", "run the paper's experiment (Sec. IV) and write its figures, logs and metrics"),
    "run": ("comanip.commands.run", "run one episode of any scenario and method"),
    "scenarios": ("comanip.commands.scenarios", "list the shipped scenarios, or print one"),
    "evaluate": ("comanip.evaluate", "Monte Carlo evaluation of every method over random episodes"),
    "tune": ("comanip.tune", "search the planner parameters with Optuna"),
    "bench": ("comanip.hardware.benchd", "serve a simulated bench over Net F/T and stage protocols"),
    "agent": ("comanip.hardware.agent", "run one arm (leader or follower) against its own sensor and stage"),
    "demo": ("comanip.hardware.demo", "start the bench and both agents as separate processes"),
    "plot": ("comanip.commands.plot", "draw a bench run (both agents' logs) as a figure"),
    "sensor": ("comanip.commands.sensor", "read one Net F/T sensor at rest: rate, mean, noise"),
    "calibrate": ("comanip.commands.calibrate", "measure the wire's stiffness, natural length and the sensor's bias with one arm"),
}


class OneLineParser(argparse.ArgumentParser):
    """An argument parser whose errors are one line on stderr (the command, the flag and what
    was wrong, and where the usage is), exit status 2."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: {message} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(
        prog="comanip",
        description="Coordinated motion planning of independent manipulators: the paper's planners, "
                    "a simulated bench, evaluation, tuning and the hardware path.",
        epilog="Run `comanip COMMAND --help` for a command's options; the README answers the rest.")
    from comanip import __version__
    parser.add_argument("--version", action="version", version=f"comanip {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (module, help_text) in COMMANDS.items():
        try:
            mod = importlib.import_module(module)
        except ModuleNotFoundError as exc:
            if exc.name and exc.name.startswith("comanip"):
                continue  # a subcommand whose module is not part of this build
            raise
        p = sub.add_parser(name, help=help_text, description=help_text)
        mod.add_arguments(p)
        p.set_defaults(_run=mod.run, _parser=p)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args, unknown = parser.parse_known_args(argv)
    if unknown:                           # named by the command's own parser, as its other errors are
        getattr(args, "_parser", parser).error(f"unrecognized arguments: {' '.join(unknown)}")
    if not getattr(args, "_run", None):
        parser.print_help()
        return 2
    try:
        with compile_note():
            code = int(args._run(args) or 0)
        if sys.stdout is not None:
            sys.stdout.flush()            # a reader gone shows here, not at the exit's flush
        return code
    except (ConfigError, PlannerInputError) as exc:
        print(f"comanip: {exc}", file=sys.stderr)
        return 2
    except ImportError as exc:          # an optional dependency: its message names the extra
        print(f"comanip: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("comanip: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        if not _stdout_reader_gone():
            raise                         # a socket's, not the output's: not ours to hide
        # `comanip scenarios paper | head`: the reader has what it wanted. Point stdout at
        # /dev/null so that the flush at exit does not fail again, and end as `head`'s
        # writers do.
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
        return 141


def compile_note():
    """A context in which, at a terminal, the engine's first compile (a cold cache: the first
    use after an install or an update) prints one line on stderr, so that the wait is not
    silence. A kernel loaded from the cache is no compile and says nothing; neither does output
    that is not a terminal. The listener lives only as long as the context."""
    if not sys.stderr.isatty():
        return contextlib.nullcontext()
    from numba.core import event

    class Note(event.Listener):
        said = False

        def on_start(self, ev):
            if not self.said:
                self.said = True
                print("comanip: compiling the engine: once after an install or an update, 20-85 s ...",
                      file=sys.stderr, flush=True)

        def on_end(self, ev):
            pass

    return event.install_listener("numba:compile", Note())


def _stdout_reader_gone() -> bool:
    """Whether stdout is a pipe or socket whose other end was closed (poll reports an error or
    a hang-up on it; a live one polls as writable only)."""
    try:
        poller = select.poll()
        poller.register(sys.stdout.fileno(), select.POLLOUT)
        return any(ev & (select.POLLERR | select.POLLHUP) for _, ev in poller.poll(0))
    except (AttributeError, OSError, ValueError):   # no poll (Windows), no real stdout
        return False


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
