"""Batch simulation: N drawn vehicles flying one experiment at once, as numpy arrays.

The paper's double loop (Fig. 2) — the position loop of eq. (3)-(6) and the attitude loop, each of
three channel laws (ADRC-GPC eq. (12)+(28), ADRC eq. (9)-(12), or PID) — and eq. (1)-(2) integrated by
RK4, with every vehicle's state, parameters, observer and controller states and noise generator held
in arrays whose last axis is the vehicle; one control period is one step for all of them.

* :mod:`.case`: what a run is (an experiment on the paper or the realistic profile), the verdicts;
* :mod:`.scalar`: one vehicle flown with the project's scalar objects, the definition the batch meets;
* :mod:`.laws`, :mod:`.physics`: the vectorized laws, loops, dynamics and noise;
* :mod:`.runner`: :func:`fly_batch`.

Vehicle i of a batch flies its scalar run, noise included: the same state at every period to the last
bit (every elementary operation as the scalar code does it, :mod:`.physics`), so the same final state,
verdicts and divergence, and the same IAE but for the order its sum adds the periods in (rounding;
``tests/test_batch.py`` holds it to 1e-9 relative).  ``adrc-sitl montecarlo`` (:mod:`sim_bridge.montecarlo`) is built on it.
"""
from __future__ import annotations

from .case import Case, Criteria, case_for, verdict
from .physics import PERTURBATION_FIELDS, perturbation_array
from .runner import BatchResult, fly_batch
from .scalar import ScalarRun, fly_scalar

__all__ = ["Case", "Criteria", "case_for", "verdict", "PERTURBATION_FIELDS", "perturbation_array",
           "BatchResult", "fly_batch", "ScalarRun", "fly_scalar"]
