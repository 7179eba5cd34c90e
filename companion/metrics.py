"""Tracking metrics of a flight or a run: IAE of eq. (49) and the peak error, per axis.

One home for the figures every runner reports (the in-process runner, the
companion's flight record, ``launch``'s ground-truth figures): the
rectangle-rule sum of |r(kT) - y(kT)| T over the samples, for x, y, z and psi.
"""
from __future__ import annotations

import numpy as np

__all__ = ["AXES", "LABELS", "iae", "error_metrics"]

AXES = ("x", "y", "z", "psi")
LABELS = {"pid": "PID", "adrc": "ADRC", "adrc-gpc": "ADRC-GPC"}   # the paper's names of the three laws


def iae(t_step: float, reference, outputs) -> dict:
    """Eq. (49) by the rectangle rule: sum |r - y| T for x, y, z, psi of (n, 4) arrays."""
    err = np.abs(np.asarray(reference) - np.asarray(outputs))
    return {a: float(err[:, i].sum() * t_step) for i, a in enumerate(AXES)}


def error_metrics(reference, outputs, t_step: float) -> dict:
    """IAE (eq. (49), :func:`iae`) and peak |r - y| per axis of (n, 4) reference and output arrays."""
    err = np.abs(np.asarray(reference) - np.asarray(outputs))
    return {"iae": iae(t_step, reference, outputs),
            "peak_error": {a: float(err[:, i].max()) for i, a in enumerate(AXES)}}
