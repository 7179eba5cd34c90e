"""Independent random streams, one per model that draws noise: the same seed number in two models' ``seed`` keys
must not give them the same numbers.

``numpy.random.PCG64(seed)`` of an integer is ``PCG64(SeedSequence(seed))``, so two models seeded alike (a mission
that gives its wind and its estimator seed 1) drew the same sequence, and one model's noise drove the other's
later in the flight.  Each model here takes its own spawn key of the seed's ``SeedSequence`` (numpy's way of
splitting one seed into independent streams; platform-independent, as PCG64 itself).  The measurement noise of
:mod:`sim_bridge.dynamics` keeps ``default_rng(seed)`` (spawn key ()), so its flights are unchanged.
"""
from __future__ import annotations

import numpy as np

__all__ = ["ESTIMATOR", "WIND", "stream"]

ESTIMATOR = 1     # sim_bridge.estimator: the published state's errors
WIND = 2          # sim_bridge.wind: the Dryden turbulence


def stream(seed: int, model: int) -> np.random.Generator:
    """The generator of ``model`` (:data:`ESTIMATOR`, :data:`WIND`) for ``seed``."""
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence(int(seed), spawn_key=(model,))))
