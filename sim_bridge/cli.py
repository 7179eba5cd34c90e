"""``adrc-sitl vehicle``: start one PX4-compatible SITL quadrotor on MAVLink 2 / UDP.

    adrc-sitl vehicle [--instance N] [--profile paper|realistic] [--lockstep|--realtime]
                      [--config vehicle.yaml] [--params params.yaml] [--seed S] [--plan plan.yaml]
                      [--offboard-url URL] [--gcs-url URL] [--tlog PATH]
                      [--truth-csv PATH]
                      [--offboard-bind HOST:PORT] [--gcs-bind HOST:PORT]

Instance N has system id N+1 and, as PX4 SITL, sends from local port
14580+N to 127.0.0.1:14540+N (offboard API) and from 18570+N to
127.0.0.1:14550 (GCS).  ``--offboard-url`` / ``--gcs-url`` replace a
destination (``udpout:HOST:PORT``; the vehicle then sends from an ephemeral
local port, or from ``--*-bind``) or make the vehicle listen
(``udpin:HOST:PORT``).  Once the sockets are bound it prints
``READY sysid=<id> offboard=<host:port> gcs=<host:port>`` (its local
addresses) on stdout; SIGTERM or SIGINT closes the logs and exits 0.

The configuration is the profile, ``--config`` merged over it, the noise
seed, and the attitude loop: the airframe's (the config's ``attitude:``)
with a partial ``--params`` file applied over it.  ``--plan`` instead reads
everything from the ``vehicle`` and ``control`` blocks of a run plan that
``adrc-sitl launch`` wrote (resolved once there; nothing else is read).
"""
from __future__ import annotations

import gc
import signal
import sys

from companion.config import airframe_layers, load_overrides, resolve_control
from companion.control.params import ControllerParams
from companion.control.schema import ConfigError, build
from mavlink_defs.connection import EndpointError, parse_url

__all__ = ["add_arguments", "run", "build_server"]


def add_arguments(parser) -> None:
    parser.add_argument("--instance", type=int, default=0, metavar="N",
                        help="instance number: system id N+1, PX4 SITL ports with offset N (default 0)")
    parser.add_argument("--profile", default=None, metavar="NAME",
                        help="vehicle profile: paper | realistic (default realistic)")
    mode = parser.add_mutually_exclusive_group()
    mode.add_argument("--lockstep", dest="lockstep", action="store_true", default=True,
                      help="the vehicle is the clock: wait for the set-point stamped t each period (default)")
    mode.add_argument("--realtime", dest="lockstep", action="store_false", help="pace by the wall clock")
    parser.add_argument("--config", metavar="vehicle.yaml", help="vehicle configuration merged over the profile")
    parser.add_argument("--params", metavar="params.yaml",
                        help="controller parameter file (ControllerParams); its attitude part and T are used")
    parser.add_argument("--seed", type=int, default=None, metavar="S", help="noise seed (overrides the config)")
    parser.add_argument("--plan", metavar="plan.yaml",
                        help="a run plan written by 'adrc-sitl launch' (its vehicle and control blocks); "
                             "excludes --profile, --config, --params and --seed")
    parser.add_argument("--offboard-url", metavar="URL", help="offboard link: udpout:HOST:PORT or udpin:HOST:PORT")
    parser.add_argument("--gcs-url", metavar="URL", help="GCS link: udpout:HOST:PORT or udpin:HOST:PORT")
    parser.add_argument("--offboard-bind", metavar="HOST:PORT", help="local address of the offboard link")
    parser.add_argument("--gcs-bind", metavar="HOST:PORT", help="local address of the GCS link")
    parser.add_argument("--tlog", metavar="PATH", help="write the vehicle-side MAVLink log (.tlog; both links, or "
                                                       "the offboard link alone with --gcs-tlog)")
    parser.add_argument("--gcs-tlog", metavar="PATH",
                        help="write the GCS link's MAVLink log here (in lockstep its high-rate streams follow the "
                             "wall clock, the offboard link's simulated time)")
    parser.add_argument("--truth-csv", metavar="PATH",
                        help="write the true paper-frame pose of every armed control period (CSV, no noise)")
    parser.add_argument("--signing-key", metavar="KEY", help="MAVLink 2 signing key file (adrc-sitl keygen): "
                        "accept only frames signed with it, sign every frame sent")
    parser.add_argument("--unsigned-readonly", action="store_true",
                        help="with --signing-key: still answer unsigned read-only requests (heartbeats, parameter "
                             "and mission reads, TIMESYNC, PING)")


def _usage(msg: str):
    from companion.cli import UsageError
    return UsageError(msg)


def _bind(value: str | None, flag: str):
    if value is None:
        return None
    try:
        ep = parse_url(f"udpin:{value}", flag)
    except EndpointError:
        raise _usage(f"{flag} {value!r}: expected HOST:PORT") from None
    return ep.address


def load_configuration(args):
    """(VehicleConfig, ControllerParams) from a run plan, or from the profile, --config, --seed and --params."""
    from sim_bridge.config import PROFILES, load_vehicle_config, vehicle_config_from_mapping
    if args.plan is not None:
        from companion.flightplan import read_run_plan
        given = [f for f, v in (("--profile", args.profile), ("--config", args.config), ("--params", args.params),
                                ("--seed", args.seed)) if v is not None]
        if given:
            raise _usage(f"--plan {args.plan}: cannot be combined with {', '.join(given)} (the plan is resolved)")
        plan = read_run_plan(args.plan)
        if "vehicle" not in plan:
            raise ConfigError(args.plan, "vehicle", "required key is missing (is this a plan written by launch?)")
        cfg = vehicle_config_from_mapping(plan["vehicle"], args.plan, "vehicle")
        return cfg, build(ControllerParams, plan["control"], args.plan, "control")
    profile = args.profile or "realistic"
    if profile not in PROFILES:
        raise _usage(f"--profile {profile!r}: allowed one of {', '.join(PROFILES)}")
    if args.seed is not None and args.seed < 0:
        raise _usage(f"--seed {args.seed}: allowed >= 0")
    cfg = load_vehicle_config(profile, args.config, args.seed)
    # The attitude loop: the profile's shipped design, the config's own attitude loop, a --params file over them.
    layers = airframe_layers(profile, cfg.attitude)
    if args.params:
        layers.append(load_overrides(ControllerParams, args.params))
    return cfg, resolve_control(layers)


def build_server(args):
    """Validate the arguments and bind the links; returns the server (sockets open)."""
    from mavlink_defs.connection import INSTANCES
    from sim_bridge.server import LinkError, VehicleServer, default_endpoints
    from sim_bridge.vehicle import Vehicle

    if args.instance not in INSTANCES:
        raise _usage(f"--instance {args.instance}: allowed {INSTANCES.start}..{INSTANCES.stop - 1} "
                     "(system id N+1 <= 255)")
    from companion.keygen import signing_key
    from companion.runfolder import check_writable
    for flag, path in (("--tlog", args.tlog), ("--gcs-tlog", args.gcs_tlog), ("--truth-csv", args.truth_csv)):
        check_writable(flag, path)        # before anything is bound or written
    key = signing_key(args.signing_key)
    if args.unsigned_readonly and key is None:
        raise _usage("--unsigned-readonly: only with --signing-key")
    cfg, control = load_configuration(args)
    off_ep, gcs_ep, off_port, gcs_port = default_endpoints(args.instance)
    off_local = gcs_local = None
    try:
        if args.offboard_url:
            off_ep = parse_url(args.offboard_url, "--offboard-url")
        else:
            off_local = ("127.0.0.1", off_port)
        if args.gcs_url:
            gcs_ep = parse_url(args.gcs_url, "--gcs-url")
        else:
            gcs_local = ("127.0.0.1", gcs_port)
    except EndpointError as exc:
        raise _usage(str(exc)) from None
    off_local = _bind(args.offboard_bind, "--offboard-bind") or off_local
    gcs_local = _bind(args.gcs_bind, "--gcs-bind") or gcs_local
    try:
        vehicle = Vehicle(cfg, control, sysid=args.instance + 1)
    except ValueError as exc:
        if isinstance(exc, ConfigError):
            if exc.where:
                raise
            # A value that only fails in combination (T with physics_dt, ...): name the files it came from.
            where = (" + ".join(str(f) for f in (args.plan, args.params, args.config) if f)
                     or f"profile {args.profile or 'realistic'}")
            raise ConfigError(where, exc.key, exc.problem) from None
        raise ConfigError(args.params or "params", "", str(exc)) from None
    try:
        return VehicleServer(vehicle, off_ep, gcs_ep, off_local, gcs_local, lockstep=args.lockstep,
                             tlog_path=args.tlog, truth_path=args.truth_csv, signing_key=key,
                             unsigned_readonly=args.unsigned_readonly, gcs_tlog_path=args.gcs_tlog)
    except LinkError as exc:
        raise _usage(str(exc)) from None


class _Stop(Exception):
    pass


def _raise_stop(signum, frame):
    raise _Stop()


def run(args) -> int:
    from companion.design_cache import enable
    enable()                            # the attitude loop's design from the per-user store, if there
    server = build_server(args)
    old = {s: signal.signal(s, _raise_stop) for s in (signal.SIGTERM, signal.SIGINT)}
    try:
        # Everything allocated so far (the dialect tables, designs) lives for the whole run: keep the
        # cyclic collector from rescanning it, which would stall the loop for milliseconds.
        gc.collect()
        gc.freeze()
        print(server.ready_line(), flush=True)
        server.serve()
    except _Stop:
        pass
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        print(server.stats_line(), file=sys.stderr, flush=True)
        server.close()
    return 0


def main(argv=None) -> int:
    """``python -m sim_bridge.cli`` = ``adrc-sitl vehicle``."""
    from companion.cli import standalone_main
    return standalone_main("vehicle", sys.modules[__name__], argv)


if __name__ == "__main__":
    sys.exit(main())
