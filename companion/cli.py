"""``adrc-sitl``: the command-line entry point.

Each subcommand lives in its own module, which provides
``add_arguments(parser)`` and ``run(args) -> int``:

=============  ====================================
reproduce      :mod:`companion.reproduce`
tune           :mod:`companion.tuning.cli`
vehicle        :mod:`sim_bridge.cli`
companion      :mod:`companion.offboard_cli`
launch         :mod:`companion.launch`
bench          :mod:`companion.bench`
=============  ====================================

Exit codes: 0 success, 1 the job ran but failed (mission incomplete, peer
lost, ...), 2 bad input (one line on stderr naming file, key, value and
what is allowed), 130 interrupted.
"""
from __future__ import annotations

import argparse
import importlib
import sys

from companion.control.schema import ConfigError

SUBCOMMANDS = {
    "reproduce": ("companion.reproduce", "run the paper's experiments in-process and print Tables 2-4"),
    "tune": ("companion.tuning.cli", "ESO bandwidth, GPC equivalent model, QFT bounds and automatic tuning"),
    "vehicle": ("sim_bridge.cli", "start one PX4-compatible SITL vehicle on MAVLink/UDP"),
    "companion": ("companion.offboard_cli", "fly a mission offboard against a PX4-like vehicle"),
    "launch": ("companion.launch", "start vehicle + companion, fly a mission, write a run folder"),
    "bench": ("companion.bench", "measure the speed of the control core and the SITL"),
}

EXIT_OK, EXIT_FAILED, EXIT_USAGE, EXIT_INTERRUPTED = 0, 1, 2, 130


class UsageError(Exception):
    """Bad input that is not a configuration file problem (a CLI value, a URL): exit code 2."""


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="adrc-sitl", description="ADRC-GPC quadrotor control over MAVLink SITL")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (module, help_text) in SUBCOMMANDS.items():
        try:
            mod = importlib.import_module(module)
        except ModuleNotFoundError as exc:
            if exc.name and module.startswith(exc.name):
                continue  # a subcommand not built yet in this checkout
            raise
        p = sub.add_parser(name, help=help_text, description=(mod.__doc__ or help_text).strip().splitlines()[0])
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
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "_run", None):
        parser.print_help()
        return EXIT_USAGE
    return _run_guarded(args.command, args._run, args)


def standalone_main(command: str, module, argv=None) -> int:
    """``python -m <module>`` = ``adrc-sitl <command>`` (same arguments, errors and exit codes), without
    importing the other subcommands (faster start-up for the processes ``launch`` starts)."""
    parser = argparse.ArgumentParser(prog=f"adrc-sitl {command}",
                                     description=(module.__doc__ or command).strip().splitlines()[0])
    module.add_arguments(parser)
    return _run_guarded(command, module.run, parser.parse_args(argv))


if __name__ == "__main__":
    # ``python -m companion.cli``: run the importable module's main, so the UsageError that subcommands
    # import from companion.cli is the class main() catches (not a second copy in __main__).
    from companion.cli import main as _main
    sys.exit(_main())
