"""``adrc-sitl``: the command-line entry point.

Each subcommand is a module that provides ``add_arguments(parser)`` and
``run(args) -> int``.  Subcommands are registered as entry points of the
group ``adrc_sitl.commands`` (``pyproject.toml``): the companion's own
(``companion``, ``tune``, ``keygen``) and the simulator's (``vehicle``, ``launch``,
``reproduce``, ``bench``, in :mod:`sim_bridge`).  This dispatcher imports only
the module of the subcommand it runs, so ``adrc-sitl companion`` on a companion
computer never loads the simulator.  It finds this distribution's own
commands by name (:data:`BUILTIN`, the same table as their registration, which a
test holds equal), without scanning every installed distribution's entry
points (about 45 ms of every command's start); another name is looked up by
that scan (a command another distribution registers).

Exit codes: 0 success, 1 the job ran but failed (mission incomplete, peer
lost, ...), 2 bad input (one line on stderr naming file, key, value and
what is allowed), 130 interrupted.
"""
from __future__ import annotations

import argparse
import functools
import importlib
import sys

from companion.control.schema import ConfigError

__all__ = ["main", "standalone_main", "OneLineParser", "die_with_parent", "PARENT_ENV", "UsageError", "positive",
           "commands", "BUILTIN", "EXIT_OK", "EXIT_FAILED", "EXIT_USAGE", "EXIT_INTERRUPTED"]

GROUP = "adrc_sitl.commands"
# This distribution's subcommands, as pyproject.toml registers them (tests/test_architecture.py holds the two
# equal): each module is imported only when its command runs.
BUILTIN = {"launch": "sim_bridge.launch", "vehicle": "sim_bridge.cli", "companion": "companion.offboard.cli",
           "reproduce": "sim_bridge.reproduce", "tune": "companion.tuning.cli", "identify": "companion.identify",
           "bench": "sim_bridge.bench", "keygen": "companion.keygen", "netem": "sim_bridge.netem",
           "log": "mavlink_defs.logtool", "montecarlo": "sim_bridge.montecarlo", "test": "sim_bridge.missiontest"}
ORDER = ("launch", "vehicle", "companion", "reproduce", "tune", "identify", "bench", "keygen", "netem")

EXIT_OK, EXIT_FAILED, EXIT_USAGE, EXIT_INTERRUPTED = 0, 1, 2, 130


class UsageError(Exception):
    """Bad input that is not a configuration file problem (a CLI value, a URL): exit code 2."""


class OneLineParser(argparse.ArgumentParser):
    """argparse with the project's usage errors: one line on stderr naming the option and what is allowed, exit
    2 (argparse's usage block only with ``--help``)."""

    def error(self, message: str):
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def positive(value, flag: str):
    """``value`` if it is None or > 0, else a UsageError naming ``flag``."""
    if value is not None and not value > 0:
        raise UsageError(f"{flag}: value {value!r} out of range; allowed > 0")
    return value


def commands() -> dict[str, str]:
    """Subcommand name -> module, from the installed entry points (and the companion's own)."""
    return dict(_registered())


@functools.lru_cache(maxsize=1)
def _registered() -> tuple:
    """The scan of the installed distributions' entry points, once per process."""
    from importlib.metadata import entry_points
    found = {ep.name: ep.value.split(":")[0] for ep in entry_points(group=GROUP)}
    found.update(BUILTIN)
    return tuple(sorted(found.items(), key=lambda kv: (ORDER.index(kv[0]) if kv[0] in ORDER else len(ORDER), kv[0])))


def _summary(module) -> str:
    return (module.__doc__ or "").strip().splitlines()[0] if module.__doc__ else ""


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The parser with every registered subcommand, or just ``only`` (imported alone)."""
    parser = OneLineParser(prog="adrc-sitl", description="ADRC-GPC quadrotor control over MAVLink SITL")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    table = {only: BUILTIN[only]} if only in BUILTIN else commands()
    for name, module in table.items():
        if only is not None and name != only:
            continue
        mod = importlib.import_module(module)
        text = _summary(mod)
        p = sub.add_parser(name, help=text, description=text)
        mod.add_arguments(p)
        p.set_defaults(_run=mod.run)
    return parser


def _run_guarded(command: str, run, args) -> int:
    """Run a subcommand; bad input becomes one line on stderr and exit code 2."""
    try:
        return int(run(args) or 0)
    except (ConfigError, UsageError) as exc:
        print(f"adrc-sitl {command}: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print(f"adrc-sitl {command}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except BrokenPipeError:
        return EXIT_FAILED


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    first = argv[0] if argv else None
    known = first if first in BUILTIN or (first and first in commands()) else None
    parser = build_parser(known)
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:       # a usage error (one line printed) or --help: its exit code, also in-process
        return int(exc.code or 0) if not isinstance(exc.code, str) else EXIT_USAGE
    if not getattr(args, "_run", None):
        parser.print_help()
        return EXIT_USAGE
    return _run_guarded(args.command, args._run, args)


PARENT_ENV = "ADRC_SITL_PARENT_PID"


def die_with_parent() -> None:
    """When started by ``launch`` (``ADRC_SITL_PARENT_PID`` set): ask the kernel for SIGTERM when that parent
    dies, even by SIGKILL (Linux ``prctl(PR_SET_PDEATHSIG)``), and end now if it is already gone."""
    import os
    want = os.environ.get(PARENT_ENV)
    if not want or not sys.platform.startswith("linux"):
        return
    import ctypes
    import signal
    try:
        ctypes.CDLL(None, use_errno=True).prctl(1, int(signal.SIGTERM), 0, 0, 0)     # PR_SET_PDEATHSIG = 1
    except (OSError, AttributeError):
        return
    if str(os.getppid()) != want:
        os.kill(os.getpid(), signal.SIGTERM)


def standalone_main(command: str, module, argv=None) -> int:
    """``python -m <module>`` = ``adrc-sitl <command>`` (same arguments, errors and exit codes)."""
    die_with_parent()
    parser = OneLineParser(prog=f"adrc-sitl {command}", description=_summary(module) or command)
    module.add_arguments(parser)
    return _run_guarded(command, module.run, parser.parse_args(argv))


if __name__ == "__main__":
    # ``python -m companion.cli``: run the importable module's main, so the UsageError that subcommands
    # import from companion.cli is the class main() catches (not a second copy in __main__).
    from companion.cli import main as _main
    sys.exit(_main())
