"""The offboard companion: the paper's position loop flown over MAVLink against a PX4-like vehicle.

* :mod:`~companion.offboard.phases` - the offboard phases (heartbeat, parameters,
  stream interval, pre-arm streaming, OFFBOARD, arming, mission, disarm or
  hand-over) as a pure transition function with an explicit table;
* :mod:`~companion.offboard.step` - the per-state control step (pure): paper-frame
  state, position loop, attitude setpoint stamped with the state's time;
* :mod:`~companion.offboard.record` - the flight record (CSV rows, metrics, result);
* :mod:`~companion.offboard.client` - :class:`OffboardClient`, the I/O: the MAVLink
  link, clocks, timers and retries, feeding events to the phases and carrying out
  their actions;
* :mod:`~companion.offboard.cli` - ``adrc-sitl companion`` (= ``python -m companion.offboard``).

Exit codes of a flight (:data:`EXIT_CODES`): 0 completed, 1 failed, 2 bad input
or no vehicle, 3 feedback lost, 4 taken over (mode change or disarm by someone
else), 5 refused by the vehicle, 130/143 interrupted / terminated.
"""
from __future__ import annotations

import importlib

# Each name and the module that defines it, loaded when first asked for (PEP 562): importing one module of the
# package (the phases' exit codes, say) does not load the client and its link.
_WHERE = {
    "error_metrics": "companion.metrics",
    **dict.fromkeys(("COMPANION_COMPID", "COMPANION_SYSID", "TYPE_MASK_ATTITUDE", "ClientOptions", "OffboardClient"),
                    "companion.offboard.client"),
    **dict.fromkeys(("EXIT_CODES", "EXIT_FAILED", "EXIT_FEEDBACK_LOST", "EXIT_INTERRUPTED", "EXIT_OK", "EXIT_REFUSED",
                     "EXIT_TAKEN_OVER", "EXIT_TERMINATED", "EXIT_USAGE"), "companion.offboard.phases"),
    **dict.fromkeys(("ROW_NAMES", "FlightCsv", "FlightResult", "flight_metrics", "read_flight_csv"),
                    "companion.offboard.record"),
    **dict.fromkeys(("ControlStep", "Setpoint", "StepResult", "VehicleState", "attitude_setpoint", "decode_odometry"),
                    "companion.offboard.step"),
}

__all__ = list(_WHERE)


def __getattr__(name: str):
    module = _WHERE.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(__all__))
