"""Fly a mission offboard: the paper's position loop against any PX4-like vehicle over MAVLink 2.

``adrc-sitl companion --connect udpin:0.0.0.0:14540 --mission MISSION [--controller
adrc-gpc|adrc|pid] [--params params.yaml]`` waits for the vehicle's heartbeat, checks it is
a multicopter, reads MPC_THR_HOVER, sets the ODOMETRY rate to the control period, streams
setpoints, enters OFFBOARD, arms, flies the mission (position loop of Fig. 2, eq. (3)-(6),
in :mod:`companion.offboard.step`), lands or finishes, disarms.  Exit codes: see
:data:`companion.offboard.EXIT_CODES` (0 only when the mission completed).  ``python -m
companion.offboard`` is the same command.

What it flies is resolved once (:mod:`companion.flightplan`): from the mission file, the
experiment it names and ``--params`` (partial, over the mission's), or from the ``mission``,
``experiment`` and ``control`` blocks of a run plan written by ``adrc-sitl launch`` (``--plan``).
"""
from __future__ import annotations

import argparse
import signal
import sys

from companion.control.params import CONTROLLER_KINDS
from companion.flightplan import flight_plan_from_run_plan, load_flight_plan, read_run_plan
from companion.metrics import AXES
from companion.offboard.client import COMPANION_COMPID, COMPANION_SYSID, ClientOptions, OffboardClient
from companion.offboard.phases import EXIT_CODES, EXIT_TERMINATED, EXIT_USAGE
from companion.runfolder import check_writable, dumps
from mavlink_defs.tlog import TlogWriter

__all__ = ["add_arguments", "run", "open_link"]


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--connect", default="udpin:0.0.0.0:14540", metavar="URL",
                   help="vehicle link: udpin:HOST:PORT (listen; PX4 SITL sends to 14540) or udpout:HOST:PORT "
                        "(default: udpin:0.0.0.0:14540)")
    p.add_argument("--mission", metavar="MISSION",
                   help="a shipped mission (setpoint, disturbance, circle, square) or a mission .yaml "
                        "(required unless --plan)")
    p.add_argument("--controller", choices=CONTROLLER_KINDS, help="position-loop law (default: the mission's)")
    p.add_argument("--params", metavar="PARAMS.yaml",
                   help="controller parameter file (the shape 'tune auto' writes; partial: applied over the "
                        "mission's and its experiment's parameters, which are over the paper's values)")
    p.add_argument("--plan", metavar="plan.yaml",
                   help="fly the mission of a run plan written by 'adrc-sitl launch' (its mission, experiment "
                        "and control blocks); excludes --mission, --controller and --params")
    p.add_argument("--tlog", metavar="PATH", help="write this side's MAVLink traffic (both directions) as a .tlog")
    p.add_argument("--csv", metavar="PATH", help="write reference, state and commands per control period")
    p.add_argument("--result", metavar="PATH", help="write the flight result as JSON")
    p.add_argument("--status-json", action="store_true",
                   help="machine-readable stdout: STATUS {json} lines while flying, RESULT {json} at the end")
    p.add_argument("--feedback-timeout", type=float, default=1.0, metavar="S",
                   help="wall-clock seconds without a state message before the companion stops streaming "
                        "(default 1.0)")
    p.add_argument("--resume", action="store_true",
                   help="after a feedback loss, wait for the feedback and resume instead of exiting")
    p.add_argument("--resume-timeout", type=float, default=30.0, metavar="S",
                   help="with --resume: how long to wait for the feedback (default 30)")
    p.add_argument("--signing-key", metavar="KEY", help="MAVLink 2 signing key file (adrc-sitl keygen): sign every "
                   "frame, accept only frames signed with it from the vehicle")
    p.add_argument("--heartbeat-timeout", type=float, default=10.0, metavar="S",
                   help="seconds to wait for the vehicle's first heartbeat (default 10)")


def open_link(url: str):
    """A MAVLink 2 UDP link in the project's dialect; a bad URL or a busy port is a UsageError."""
    from companion.cli import UsageError
    from mavlink_defs.connection import EndpointError, connect
    try:
        return connect(url, source_system=COMPANION_SYSID, source_component=COMPANION_COMPID, what="--connect")
    except EndpointError as exc:
        raise UsageError(str(exc)) from None


def run(args) -> int:
    from companion.design_cache import enable
    from mavlink_defs.connection import EndpointError, parse_url
    enable()                            # the position loop's design from the per-user store, if there
    from companion.cli import UsageError
    from companion.cli import positive
    opts = ClientOptions(heartbeat_timeout=positive(args.heartbeat_timeout, "--heartbeat-timeout"),
                         feedback_timeout=positive(args.feedback_timeout, "--feedback-timeout"),
                         resume=args.resume, resume_timeout=positive(args.resume_timeout, "--resume-timeout"))
    try:
        parse_url(args.connect, "--connect")
    except EndpointError as exc:
        raise UsageError(str(exc)) from None
    if args.plan is not None:
        given = [f for f, v in (("--mission", args.mission), ("--controller", args.controller),
                                ("--params", args.params)) if v is not None]
        if given:
            raise UsageError(f"--plan {args.plan}: cannot be combined with {', '.join(given)} (the plan is resolved)")
        plan = flight_plan_from_run_plan(read_run_plan(args.plan), args.plan)
    elif args.mission is None:
        raise UsageError("--mission is required (or --plan)")
    else:
        plan = load_flight_plan(args.mission, args.params, args.controller)
    mission = plan.mission
    for flag, path in (("--tlog", args.tlog), ("--csv", args.csv), ("--result", args.result)):
        check_writable(flag, path)   # before any socket is opened: bad input loses nothing
    from companion.keygen import signing_key
    key = signing_key(args.signing_key)
    conn = open_link(args.connect)
    machine = args.status_json
    out = sys.stdout

    def log(text: str) -> None:
        print(f"companion: {text}", file=sys.stderr, flush=True)

    def on_status(st: dict) -> None:
        if machine:
            out.write("STATUS " + dumps(st) + "\n")
            out.flush()

    tlog = TlogWriter(args.tlog) if args.tlog else None
    client = OffboardClient(conn, plan, url=args.connect, options=opts, tlog=tlog, csv_path=args.csv,
                            log=log, on_status=on_status, signing_key=key)
    previous = signal.signal(signal.SIGTERM, lambda *_: client.request_stop(EXIT_TERMINATED, "terminated"))
    try:
        log(f"mission {mission.name} ({len(mission.segments)} segments), waiting for a vehicle on {args.connect}")
        result = client.run()
    finally:
        signal.signal(signal.SIGTERM, previous)
        conn.close()
    doc = result.to_json()
    if args.result:
        from companion.runfolder import write_json
        write_json(args.result, doc)
    if machine:
        out.write("RESULT " + dumps(doc) + "\n")
        out.flush()
    if result.exit_code == EXIT_USAGE:
        print(f"adrc-sitl companion: error: {result.reason}", file=sys.stderr)
        return EXIT_USAGE
    iae = doc["iae"]
    summary = " ".join(f"{a} {iae[a]:.4f}" for a in AXES)
    log(f"{result.reason} (exit {result.exit_code}: {EXIT_CODES.get(result.exit_code, '?')}); "
        f"IAE {summary}; time in offboard {result.time_in_offboard:.2f} s")
    if not machine:
        print(dumps({k: doc[k] for k in ("mission", "completed", "exit_code", "reason", "iae",
                                               "peak_error", "time_in_offboard")}))
    return result.exit_code


def main(argv=None) -> int:
    """``python -m companion.offboard`` = ``adrc-sitl companion``."""
    from companion.cli import standalone_main
    return standalone_main("companion", sys.modules[__name__], argv)


if __name__ == "__main__":
    sys.exit(main())
