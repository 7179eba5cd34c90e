"""QFT tuning of ADRC-GPC (Section IV of the paper): ESO bandwidth, 2-DOF model, bounds, automatic tuning.

* :mod:`.spec` -- tuning specifications (uncertainty sets, eq. (36)-(37) criterion, QFT bounds, search);
* :mod:`.models` -- G_eq, G_p, G_0, G_n of eq. (29)-(35), C and F_p at z = exp(jwT), the exact sampled loop;
* :mod:`.eso_select` -- the admissible omega_o interval, eq. (36)-(37);
* :mod:`.qft` -- templates, bounds of eq. (42), loop and tracking checks, eq. (38)-(47);
* :mod:`.autotune` -- the parameter search behind ``adrc-sitl tune auto``;
* :mod:`.figures` -- PNG analogues of Fig. 8-12 (matplotlib, optional);
* :mod:`.cli` -- ``adrc-sitl tune``.

Frequency responses are numpy polynomial evaluations (s = jw, z = exp(jwT)); python-control is not needed.
"""
from .autotune import Infeasible, TuneResult, autotune
from .eso_select import ESOInterval, select_omega_o
from .qft import Bounds, QFTCheck, Templates, bounds_at, check_design, compute_bounds, make_templates
from .spec import TuningSpec, load_spec

__all__ = [
    "TuningSpec", "load_spec", "ESOInterval", "select_omega_o", "Templates", "make_templates", "Bounds",
    "bounds_at", "compute_bounds", "QFTCheck", "check_design", "TuneResult", "Infeasible", "autotune",
]
