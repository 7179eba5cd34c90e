"""ESO bandwidth selection, eq. (35)-(37) (Section IV-B).

The uncertain parameters are gridded (``grid`` linear values per range,
d^n plants).  A bandwidth omega_o is admissible when, for every plant,

    (36)  |20 lg |G_p(jw)|| <= m_p   for w in Omega_p  (estimation accuracy),
    (37)   20 lg |G_n(jw)|  <= m_n   for w in Omega_n  (noise immunity).

Both sets are sampled (log-spaced, ends included) rather than reduced to
their first point: the paper's shortcut (check only w = 0.01 and w = 200,
since |G_p| rises and |G_n| falls monotonically there) is then a tested fact,
not an assumption.  omega_o is scanned over ``eso.search`` and each edge of
the admissible set is refined by bisection.

With the printed eq. (35) the position loop gives [23.44, 66.67] (paper:
[23.4, 66.5]) and the attitude loop [37.50, 66.67] (paper: [37.5, 66.7]).
The noise path derived from the ESO of eq. (9) (``noise_model:
eso-structure``, see :mod:`companion.tuning.models`) keeps the lower end and
moves the upper end to about 104.8.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from companion.control.schema import ConfigError

from .models import Gn, Gp
from .spec import ESOCriterion, plant_samples

__all__ = ["ESOInterval", "accuracy_db", "noise_db", "select_omega_o"]


@dataclass(frozen=True)
class ESOInterval:
    """The admissible omega_o interval and what binds each end."""

    loop: str
    omega_o_min: float
    omega_o_max: float
    plants: int
    noise_model: str
    lower_plant: dict      # the plant (and frequency) that sets omega_o_min
    upper_plant: dict      # ... omega_o_max

    def as_json(self) -> dict:
        return {"loop": self.loop, "omega_o_min": self.omega_o_min, "omega_o_max": self.omega_o_max,
                "plants": self.plants}


def _worst(values_db: np.ndarray):
    """values (F, n_wo, K) -> worst value (n_wo,) and the (F, K) index of it."""
    F, n, K = values_db.shape
    flat = np.moveaxis(values_db, 1, 0).reshape(n, F * K)
    idx = np.argmax(flat, axis=1)
    return flat[np.arange(n), idx], np.unravel_index(idx, (F, K))


def _eval(kind: str, omega_o, samples: dict, crit: ESOCriterion, b0: float):
    wo = np.atleast_1d(np.asarray(omega_o, float))
    K = samples["a"].size
    a = np.tile(samples["a"], wo.size)
    b = np.tile(samples["b"], wo.size)
    wor = np.repeat(wo, K)
    if kind == "accuracy":
        w = np.geomspace(*crit.omega_p, crit.points) if crit.omega_p[0] != crit.omega_p[1] else np.array(crit.omega_p[:1])
        v = np.abs(20 * np.log10(np.abs(Gp(w, wor, a, b, b0))))
    else:
        w = np.geomspace(*crit.omega_n, crit.points) if crit.omega_n[0] != crit.omega_n[1] else np.array(crit.omega_n[:1])
        v = 20 * np.log10(np.abs(Gn(w, wor, a, crit.noise_model, b, b0)))
    worst, (fi, ki) = _worst(v.reshape(w.size, wo.size, K))
    return worst, w[fi], ki


def accuracy_db(omega_o, samples: dict, crit: ESOCriterion, b0: float = 1.0) -> np.ndarray:
    """Worst |20 lg|G_p|| over Omega_p and the plants, per omega_o (constraint (36))."""
    return _eval("accuracy", omega_o, samples, crit, b0)[0]


def noise_db(omega_o, samples: dict, crit: ESOCriterion, b0: float = 1.0) -> np.ndarray:
    """Worst 20 lg|G_n| over Omega_n and the plants, per omega_o (constraint (37))."""
    return _eval("noise", omega_o, samples, crit, b0)[0]


def _bisect(f, lo: float, hi: float, ok_lo: bool, rel: float = 1e-9) -> float:
    """The edge between lo (f ok == ok_lo) and hi (ok == not ok_lo), on a log scale."""
    for _ in range(200):
        if hi / lo - 1 < rel:
            break
        mid = np.sqrt(lo * hi)
        if f(mid) == ok_lo:
            lo = mid
        else:
            hi = mid
    return lo if ok_lo else hi


def select_omega_o(tuning, loop: str = "position", b0: float = 1.0, scan: int = 400) -> ESOInterval:
    """The admissible ESO bandwidth interval of eq. (36)-(37) for a loop's tuning spec."""
    crit: ESOCriterion = tuning.eso
    samples = plant_samples(tuning.plant, channels=False)
    K = samples["a"].size
    grid = np.geomspace(crit.search[0], crit.search[1], scan)
    acc = accuracy_db(grid, samples, crit, b0)
    noi = noise_db(grid, samples, crit, b0)
    ok36 = acc <= crit.m_p
    ok37 = noi <= crit.m_n
    ok = ok36 & ok37
    key = f"{loop}.eso"

    def f36(w):
        return bool(accuracy_db([w], samples, crit, b0)[0] <= crit.m_p)

    def f37(w):
        return bool(noise_db([w], samples, crit, b0)[0] <= crit.m_n)

    def first_ok(f, okv):
        i = int(np.flatnonzero(okv)[0])
        return grid[0] if i == 0 else _bisect(f, grid[i - 1], grid[i], False)

    def last_ok(f, okv):
        i = int(np.flatnonzero(okv)[-1])
        return grid[-1] if i == grid.size - 1 else _bisect(f, grid[i], grid[i + 1], True)

    def describe36():
        where = f"(36) |G_p| within m_p={crit.m_p:g} dB on {list(crit.omega_p)} rad/s"
        if not ok36.any():
            return f"{where} holds for no omega_o in {list(crit.search)}"
        return f"{where} needs omega_o >= {first_ok(f36, ok36):.4g}"

    def describe37():
        where = f"(37) |G_n| <= m_n={crit.m_n:g} dB on {list(crit.omega_n)} rad/s"
        if not ok37.any():
            return f"{where} holds for no omega_o in {list(crit.search)}"
        return f"{where} needs omega_o <= {last_ok(f37, ok37):.4g}"

    if not ok.any():
        raise ConfigError("", key, f"unreachable: no omega_o satisfies both constraints: {describe36()}; {describe37()}")
    idx = np.flatnonzero(ok)
    if np.any(np.diff(idx) != 1):
        raise ConfigError("", key, "the admissible omega_o set is not one interval over the search range "
                                   f"{list(crit.search)}; narrow eso.search")
    i0, i1 = idx[0], idx[-1]

    def edge(i_in: int, i_out: int) -> float:
        w_in, w_out = grid[i_in], grid[i_out]

        def f(w):
            return f36(w) and f37(w)
        return _bisect(f, w_in, w_out, True) if w_in < w_out else _bisect(f, w_out, w_in, False)

    lo = grid[0] if i0 == 0 else edge(i0, i0 - 1)
    hi = grid[-1] if i1 == grid.size - 1 else edge(i1, i1 + 1)

    def binding(kind, w):
        _, freq, ki = _eval(kind, [w], samples, crit, b0)
        k = int(ki[0])
        return {"kf": float(samples["kf"][k]), "inertia": float(samples["inertia"][k]),
                "b": float(samples["b"][k]), "omega": float(freq[0])}

    return ESOInterval(loop=loop, omega_o_min=float(lo), omega_o_max=float(hi), plants=K,
                       noise_model=crit.noise_model, lower_plant=binding("accuracy", lo),
                       upper_plant=binding("noise", hi))
