"""The run plan: a launch's inputs resolved once, before any process starts or any file is written.

``adrc-sitl launch`` reads each input file once (the mission, the paper
experiment it names, the vehicle profile, a ``--params`` file), layers the
controller parameters (:func:`companion.config.resolve_control`), merges the
experiment's ``conditions:`` block, the seed and ``--vehicle-param`` values
into the profile's vehicle configuration, validates the whole, and writes it
to the run folder as ``plan.yaml``:

=============  ==============================================================
``mission``    the mission, as :func:`companion.mission.build_mission` reads it
``experiment`` the controller's side of the paper experiment (or null)
``control``    both loops' parameters, fully resolved
``vehicle``    the vehicle configuration (profile, conditions, parameters), resolved
``launch``     how the run was started (profile, lockstep, seed, controller, instance,
               ground-station link, what follows a take-over)
=============  ==============================================================

Both child processes read this one file (``--plan``): the companion its
``mission``, ``experiment`` and ``control`` blocks, the vehicle its
``vehicle`` and ``control`` blocks.

Beside a ground station: ``--gcs-url none`` gives the vehicle no link
traffic to a ground station (it listens on a free loopback port and answers
only one that connects there), and ``--after-takeover`` says whether the
vehicle stays up after a ground station or a failsafe takes it over
(:func:`after_takeover_policy`: ``wait`` where a person is at the
terminal, ``stop`` for scripts).
"""
from __future__ import annotations

import pathlib
from dataclasses import dataclass

import yaml

from companion.cli import UsageError, positive
from companion.config import load_mapping, load_overrides
from companion.control.params import ControllerParams
from companion.control.schema import ConfigError, to_mapping
from companion.flightplan import FlightPlan, plan_for
from companion.mission import Pose, Timeline, build_mission, mission_experiment, mission_path
from companion.runfolder import atomic_write_text
from mavlink_defs.connection import INSTANCES, EndpointError, parse_url
from sim_bridge.conditions import check_control_period
from sim_bridge.config import VehicleConfig, check_profile, load_profile_data, merge, vehicle_config_from_mapping
from sim_bridge.estimator import EstimatorParams

__all__ = ["RunPlan", "plan_from_args", "PLAN_FILE", "GCS_NONE", "AFTER_TAKEOVER", "after_takeover_policy",
           "gcs_url_from_arg"]

PLAN_FILE = "plan.yaml"
GCS_NONE = "none"                 # --gcs-url none: no ground-station link traffic
AFTER_TAKEOVER = ("wait", "stop")
EXACT_STATE = to_mapping(EstimatorParams())   # the estimator model off: the state as it is


@dataclass(frozen=True)
class RunPlan:
    flight: FlightPlan
    vehicle: VehicleConfig
    profile: str
    mission_file: pathlib.Path
    realtime: bool
    instance: int
    gcs_url: str
    feedback_timeout: float | None
    timeout: float
    flight_time: float
    out: pathlib.Path
    plots: bool
    json: bool
    signing_key: pathlib.Path | None = None    # a given key file; None: a new key per run (unless unsigned)
    signing: bool = True
    after_takeover: str = "stop"              # "wait": the vehicle stays up after a take-over until interrupted
    timeout_given: bool = False               # --timeout given: it bounds the wait after a take-over too

    @property
    def mission(self):
        return self.flight.mission

    @property
    def experiment(self):
        return self.flight.experiment

    @property
    def control(self) -> ControllerParams:
        return self.flight.control

    @property
    def controller(self) -> str:
        return self.flight.controller

    def blocks(self) -> dict:
        return dict(self.flight.blocks(), vehicle=to_mapping(self.vehicle),
                    launch={"profile": self.profile, "lockstep": not self.realtime, "controller": self.controller,
                            "seed": self.vehicle.conditions.seed, "instance": self.instance,
                            "gcs_url": self.gcs_url, "after_takeover": self.after_takeover,
                            "mission_file": str(self.mission_file),
                            "signing": (str(self.signing_key) if self.signing_key else "per run") if self.signing
                            else False})

    def write(self, run_dir: pathlib.Path) -> pathlib.Path:
        head = "# adrc-sitl launch: the run's inputs, resolved once; both processes read this file (--plan)\n"
        return atomic_write_text(run_dir / PLAN_FILE, head + yaml.safe_dump(self.blocks(), sort_keys=False))


def _vehicle_params(items) -> dict:
    """``NAME=VALUE`` strings -> {name: value}, each checked against the vehicle's parameter table."""
    from sim_bridge.params import ParamStore
    store = ParamStore()
    out = {}
    for item in items:
        name, sep, text = item.partition("=")
        name = name.strip().upper()
        try:
            value = float(text)
        except ValueError:
            value = None
        if not sep or value is None:
            raise UsageError(f"--vehicle-param {item!r}: expected NAME=NUMBER")
        if store.spec(name) is not None and store.spec(name).path:
            # The attitude loop is part of the run plan's control block, layered once: not a second path.
            raise UsageError(f"--vehicle-param {name}: an attitude-loop parameter; give it in a --params file "
                             f"(attitude: ...) so the plan resolves it with the other layers")
        if value.is_integer():
            value = int(value)
        err = store.check(name, value)
        if err:
            raise UsageError(f"--vehicle-param {name}: {err}")
        out[name] = value
    return out


def after_takeover_policy(given: str | None, interactive: bool) -> str:
    """What follows a take-over: the ``--after-takeover`` value, else ``wait`` when a person runs launch at a
    terminal (they end it with Ctrl-C) and ``stop`` otherwise (a script or CI never waits on a vehicle)."""
    if given is not None:
        if given not in AFTER_TAKEOVER:
            raise UsageError(f"--after-takeover: {given!r}: allowed one of {', '.join(AFTER_TAKEOVER)}")
        return given
    return "wait" if interactive else "stop"


def gcs_url_from_arg(value: str) -> str:
    """``--gcs-url``: ``none``, or a URL in its canonical form (``udpout:127.0.0.1:14550``)."""
    if value.strip().lower() == GCS_NONE:
        return GCS_NONE
    try:
        return str(parse_url(value, "--gcs-url"))
    except EndpointError as exc:
        raise UsageError(str(exc)) from None


def plan_from_args(args, interactive: bool = False) -> RunPlan:
    """Resolve ``adrc-sitl launch``'s arguments into a :class:`RunPlan` (each input file parsed once).

    ``interactive``: a person runs launch at a terminal (the default of ``--after-takeover``)."""
    gcs_url = gcs_url_from_arg(args.gcs_url)
    after_takeover = after_takeover_policy(getattr(args, "after_takeover", None), interactive)
    if args.instance not in INSTANCES:
        raise UsageError(f"--instance: value {args.instance} out of range; allowed "
                         f"{INSTANCES.start}..{INSTANCES.stop - 1}")
    if args.seed is not None and args.seed < 0:
        raise UsageError(f"--seed: value {args.seed} out of range; allowed >= 0")
    positive(args.timeout, "--timeout")
    positive(args.feedback_timeout, "--feedback-timeout")
    vehicle_params = _vehicle_params(args.vehicle_param)

    mission_file = mission_path(args.mission)
    where = str(mission_file)
    mission = build_mission(load_mapping(mission_file), where, default_name=mission_file.stem)
    experiment = mission_experiment(mission, where)
    conditions = dict(experiment.conditions) if experiment is not None else {}
    if experiment is not None:
        # A paper experiment defines its measurement (its noise, Table 3's or none): the state as it is, on any
        # profile, unless the experiment or the mission gives an estimate (over the state as it is).
        conditions["estimator"] = merge(EXACT_STATE, conditions.get("estimator", {}))
    if any(getattr(seg, "relative", False) for seg in mission.segments):
        # Flown from where the segment starts (after a take-off): the vehicle keeps its profile's initial state
        # and flies in the experiment's noise, perturbation and disturbance.
        for key in ("initial_position", "initial_attitude"):
            conditions.pop(key, None)
    if args.profile is not None:
        profile = check_profile(args.profile)
    else:
        profile = check_profile(mission.profile, where, "profile")

    # The vehicle: its profile, the experiment's conditions, the mission's, the seed and the given parameters.
    data = merge(load_profile_data(profile), {"name": mission.name})
    if conditions:
        data = merge(data, {"conditions": conditions})
    if mission.conditions:
        data = merge(data, {"conditions": mission.conditions})
    if args.seed is not None:
        # One seed for every model that draws noise; each draws its own stream of it (sim_bridge.streams).
        data = merge(data, {"conditions": {"seed": args.seed, "wind": {"seed": args.seed},
                                           "estimator": {"seed": args.seed}}})
    if vehicle_params:
        data = merge(data, {"params": vehicle_params})
    vwhere = f"{where} (vehicle: profile {profile}" + (f" + experiment {mission.experiment})" if experiment else ")")
    vehicle = vehicle_config_from_mapping(data, vwhere)

    params = load_overrides(ControllerParams, args.params) if args.params else None
    flight = plan_for(mission, where, params, args.controller, profile, vehicle.attitude, experiment=experiment)
    try:
        check_control_period(flight.control.T, vehicle.conditions.physics_dt,
                             latency=vehicle.conditions.estimator.latency)
    except ConfigError as exc:
        sources = " + ".join([where] + ([str(args.params)] if args.params else []))
        raise ConfigError(sources, exc.key, exc.problem) from None
    start = Pose(*vehicle.conditions.initial_position, 0.0)
    flight_time = Timeline(mission, start, experiment).max_total()
    realtime = bool(args.realtime)
    # Lockstep runs at tens of times real time; allow real time plus start-up either way.
    timeout = args.timeout if args.timeout is not None else 60.0 + flight_time * (1.5 if realtime else 1.0)
    if args.signing_key is not None:
        from companion.keygen import signing_key
        signing_key(args.signing_key)         # a bad key file is refused before anything starts
    return RunPlan(flight, vehicle, profile, mission_file, realtime, args.instance, gcs_url, args.feedback_timeout,
                   timeout, flight_time, pathlib.Path(args.out), not args.no_plots, bool(args.json),
                   pathlib.Path(args.signing_key) if args.signing_key else None, not args.no_signing,
                   after_takeover, args.timeout is not None)
