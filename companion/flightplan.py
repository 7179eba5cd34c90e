"""What one companion process flies, resolved once: the mission, its paper experiment, both loops' parameters.

Two sources, one result (:class:`FlightPlan`):

* files (``adrc-sitl companion --mission M [--params P] [--controller C]``):
  the mission file, the experiment file it names and the ``--params`` file,
  each parsed once, layered as :func:`companion.config.resolve_control` says;
* a run plan (``--plan plan.yaml``, written by ``adrc-sitl launch``): the
  same three things already resolved, in the blocks ``mission``,
  ``experiment`` and ``control``.  The vehicle reads the ``vehicle`` and
  ``control`` blocks of the same file; nothing is resolved twice.
"""
from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any, Mapping

from companion.config import airframe_layers, airframe_limits, load_mapping, load_overrides, resolve_control
from companion.control.params import ControllerParams
from companion.control.schema import ConfigError, Overrides, build, to_mapping
from companion.experiment import ExperimentSpec, experiment_spec
from companion.mission import AIRFRAME_LIMITS, Mission, build_mission, mission_experiment, mission_path, mission_to_mapping

__all__ = ["FlightPlan", "plan_for", "control_layers", "load_flight_plan", "flight_plan_from_run_plan",
           "read_run_plan", "RUN_PLAN_BLOCKS"]

RUN_PLAN_BLOCKS = ("mission", "experiment", "control", "vehicle", "launch")


@dataclass(frozen=True)
class FlightPlan:
    mission: Mission
    experiment: ExperimentSpec | None
    control: ControllerParams

    @property
    def controller(self) -> str:
        """The position loop's law."""
        return self.control.position.controller

    def blocks(self) -> dict:
        """The run-plan blocks this plan is read back from (:func:`flight_plan_from_run_plan`)."""
        exp = None
        if self.experiment is not None:
            # Of the vehicle's conditions (in the vehicle block) the companion keeps only the experiment's start.
            exp = to_mapping(self.experiment)
            exp["conditions"] = {"initial_position": list(self.experiment.initial_position),
                                 "initial_attitude": list(self.experiment.initial_attitude)}
        return {"mission": mission_to_mapping(self.mission), "experiment": exp, "control": to_mapping(self.control)}


_READ = object()


def control_layers(exp: ExperimentSpec | None, profile: str | None, vehicle_attitude: Overrides | None = None
                   ) -> list[Overrides | None]:
    """The controller parameter layers of a flight up to its experiment (:func:`companion.config.resolve_control`
    applies each over the one before): the experiment's readings of the paper's values
    (:meth:`companion.experiment.Readings.overrides`), the airframe's design for ``profile`` (it
    replaces the paper's values), the vehicle's own attitude loop, the experiment's ``control:``."""
    return [exp.readings.overrides() if exp is not None else None, *airframe_layers(profile, vehicle_attitude),
            exp.control if exp is not None else None]


def plan_for(mission: Mission, where: str = "", params: Overrides | None = None, controller: str | None = None,
             profile: str | None = None, vehicle_attitude: Overrides | None = None,
             experiment=_READ) -> FlightPlan:
    """The flight of a built mission: its experiment (read from its file unless given), the parameters
    layered (:func:`companion.config.resolve_control`) over the airframe's design for ``profile`` (default:
    the mission's) and the vehicle's own attitude loop, when given."""
    exp = mission_experiment(mission, where) if experiment is _READ else experiment
    if mission.limits is AIRFRAME_LIMITS:
        # No limits block: the airframe's (a mission's own block, or null, stands as given).
        own = airframe_limits(profile or mission.profile)
        if own is not None:
            mission = replace(mission, limits=own)
    layers = [*control_layers(exp, profile or mission.profile, vehicle_attitude), mission.control, params]
    control = resolve_control(layers, controller, mission.controller, both_loops=exp is not None)
    return FlightPlan(mission, exp, control)


def load_flight_plan(mission: str, params: str | None = None, controller: str | None = None,
                     profile: str | None = None) -> FlightPlan:
    """From files: a shipped mission name or a mission file, an optional ``--params`` file and law."""
    path = mission_path(mission)
    m = build_mission(load_mapping(path), str(path), default_name=path.stem)
    return plan_for(m, str(path), load_overrides(ControllerParams, params) if params else None, controller,
                    profile)


def read_run_plan(path) -> dict:
    """A run plan file's blocks (parsed once), checked for its top-level shape."""
    data = load_mapping(path)
    for k in data:
        if k not in RUN_PLAN_BLOCKS:
            raise ConfigError(str(path), str(k), f"unknown key; allowed keys: {', '.join(RUN_PLAN_BLOCKS)}")
    for k in ("mission", "control"):
        if k not in data:
            raise ConfigError(str(path), k, "required key is missing (is this a plan written by launch?)")
    return data


def flight_plan_from_run_plan(data: Mapping[str, Any], where: str) -> FlightPlan:
    """The companion's part of a run plan: its mission, experiment and control blocks."""
    mission = build_mission(data["mission"], f"{where}: mission")
    raw_exp = data.get("experiment")
    exp = experiment_spec(raw_exp, where, "experiment") if raw_exp is not None else None
    return FlightPlan(mission, exp, build(ControllerParams, data["control"], where, "control"))
