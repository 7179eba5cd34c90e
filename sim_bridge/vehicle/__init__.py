"""The SITL vehicle's flight logic without I/O: PX4's rules as pure objects, composed with the physics.

* :mod:`.commander` - vehicle status, arming checks, mode-change rules, flight commands;
* :mod:`.failsafe` - the offboard-loss failsafe (COM_OF_LOSS_T, COM_FAIL_ACT_T, COM_OBL_RC_ACT);
* :mod:`.land_detector` - landed and takeoff detection, auto-disarm (COM_DISARM_LAND, COM_DISARM_PRFLT);
* :mod:`.navigator` - the references of takeoff, land, return and hold for the built-in position loop;
* :mod:`.core` - :class:`Vehicle`: the above with the physics (:mod:`sim_bridge.dynamics`), the
  measurement noise and the attitude loop, one control period at a time.
"""
from .commander import Event, Status
from .core import Vehicle, thrust_body_z

__all__ = ["Vehicle", "Event", "Status", "thrust_body_z"]
