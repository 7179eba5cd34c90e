"""PNG analogues of the paper's tuning figures (Fig. 8-12).

* Fig. 8: Bode magnitude of G_p (eq. (34)) for several omega_o, worst plant, with the m_p band on Omega_p;
* Fig. 9: Bode magnitude of G_n, eq. (35) as printed and the ESO-structure noise path, with m_n on Omega_n;
* Fig. 10: the templates on the Nichols chart, nominal plant marked "+";
* Fig. 11: the bounds of eq. (42) per frequency (solid: |L0| must lie above, dotted: below) with the
  nominal L0(jw) = C G_eq,0 (solid) and G_eq,0 alone (dashed, "before loop shaping");
* Fig. 12: the tracking bounds of eq. (46)-(47) with the envelope of |Phi| over the template.

matplotlib is the optional ``plot`` extra, imported lazily (Agg backend) through
:func:`companion.plots.pyplot`, which raises a clear ``PlotsUnavailable`` when it is missing.
"""
from __future__ import annotations

import pathlib

import numpy as np

from companion.plots import pyplot, save_figure

from .eso_select import ESOInterval
from .models import C_response, Fp_response, Gn, Gp
from .qft import compute_bounds, make_templates
from .spec import plant_samples

__all__ = ["eso_figures", "qft_figures"]


def _plt():
    return pyplot()


def _nichols_phase(z):
    """Phase in degrees, unwrapped along the curve and shifted into [-360, 0) at its start."""
    ph = np.degrees(np.unwrap(np.angle(z)))
    return ph - 360.0 * np.floor((ph[0] + 360.0) / 360.0) if ph.size else ph


def eso_figures(tuning, iv: ESOInterval, out_dir, loop: str) -> list[pathlib.Path]:
    """Fig. 8 and 9 for a loop; returns the written paths."""
    plt = _plt()
    out = pathlib.Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    smp = plant_samples(tuning.plant)
    k = int(np.argmax(smp["a"]))
    a, b = smp["a"][k], smp["b"][k]
    crit = tuning.eso
    wos = sorted({round(v, 2) for v in (iv.omega_o_min / 4, iv.omega_o_min / 2, iv.omega_o_min,
                                        np.sqrt(iv.omega_o_min * iv.omega_o_max), iv.omega_o_max,
                                        2 * iv.omega_o_max)})
    written = []

    w = np.geomspace(1e-3, 1e3, 600)
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for wo in wos:
        ax.semilogx(w, 20 * np.log10(np.abs(Gp(w, np.array([wo]), a, b)[:, 0])), label=f"omega_o = {wo:g}")
    ax.axhspan(-crit.m_p, crit.m_p, color="0.85", label=f"|20 lg|Gp|| <= {crit.m_p:g} dB")
    ax.axvspan(*crit.omega_p, color="C9", alpha=0.08, label="Omega_p")
    ax.set_xlabel("w (rad/s)")
    ax.set_ylabel("|G_p| (dB)")
    ax.set_title(f"Fig. 8 analogue: G_p, {loop} loop, worst plant a = {a:.4g}")
    ax.set_ylim(-0.2, 0.05)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7, loc="lower right")
    written.append(save_figure(fig, out / f"fig8_{loop}_gp_bode.png"))

    w = np.geomspace(1.0, 1e5, 600)
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for i, wo in enumerate(wos):
        c = f"C{i}"
        ax.semilogx(w, 20 * np.log10(np.abs(Gn(w, np.array([wo]), a, "eq35", b)[:, 0])), color=c,
                    label=f"omega_o = {wo:g}, eq. (35)")
        ax.semilogx(w, 20 * np.log10(np.abs(Gn(w, np.array([wo]), a, "eso-structure", b)[:, 0])), "--", color=c,
                    lw=0.8)
    ax.axhline(crit.m_n, color="k", lw=0.8, label=f"m_n = {crit.m_n:g} dB")
    ax.axvspan(crit.omega_n[0], w[-1], color="C9", alpha=0.08, label="Omega_n")
    ax.set_xlabel("w (rad/s)")
    ax.set_ylabel("|G_n| (dB)")
    ax.set_title(f"Fig. 9 analogue: G_n, {loop} loop (dashed: noise path of the ESO of eq. (9))")
    ax.set_ylim(-80, 10)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7, loc="lower left")
    written.append(save_figure(fig, out / f"fig9_{loop}_gn_bode.png"))
    return written


def qft_figures(tuning, design, loop_params, iv: ESOInterval, T: float, out_dir, loop: str) -> list[pathlib.Path]:
    """Fig. 10-12 for a loop's design; returns the written paths."""
    plt = _plt()
    out = pathlib.Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    qft = tuning.qft
    eso = loop_params.eso
    interval = (iv.omega_o_min, iv.omega_o_max)
    fb = loop_params.gpc.feedback
    tp = make_templates(tuning, eso.omega_o, interval, T, b0=eso.b0, discretization=eso.discretization, feedback=fb)
    design_w = np.array(sorted(qft.frequencies), float)
    idx = [int(np.argmin(np.abs(tp.omega - w))) for w in design_w]
    written = []

    # Fig. 10: templates.
    fig, ax = plt.subplots(figsize=(7, 5))
    for j, i in enumerate(idx):
        P = tp.P[i]
        ph = np.degrees(np.angle(P))
        ph0 = np.degrees(np.angle(tp.nominal[i]))
        ph = ph0 + ((ph - ph0 + 180) % 360 - 180)
        ax.plot(ph, 20 * np.log10(np.abs(P)), "o", ms=2.5, color=f"C{j % 10}", label=f"{tp.omega[i]:g} rad/s")
        ax.plot(ph0, 20 * np.log10(abs(tp.nominal[i])), "k+", ms=10)
    ax.set_xlabel("phase (deg)")
    ax.set_ylabel("magnitude (dB)")
    ax.set_title(f"Fig. 10 analogue: templates, {loop} loop ({tp.plants} plants, G_eq {tp.model})")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7)
    written.append(save_figure(fig, out / f"fig10_{loop}_templates.png"))

    # Fig. 11: bounds and the nominal open loop on the Nichols chart.
    bounds = compute_bounds(tp, qft)
    wd = np.geomspace(min(tp.omega) / 2, min(np.pi / T, 2 * max(tp.omega)), 800)
    tpd = make_templates(tuning, eso.omega_o, interval, T, omega=wd, b0=eso.b0, discretization=eso.discretization,
                         feedback=fb)
    L = C_response(design, wd) * tpd.nominal
    fig, ax = plt.subplots(figsize=(8, 6))
    for j, bd in enumerate(bounds):
        c = f"C{j % 10}"
        ph, lo, hi = bd.nichols("combined")
        order = np.argsort(ph)
        lo = np.where(np.isfinite(lo), lo, np.nan)[order]
        hi = np.where(np.isfinite(hi), hi, np.nan)[order]
        for m in range(hi.shape[1]):
            if not np.any(np.isfinite(hi[:, m])):
                continue
            ax.plot(ph[order], hi[:, m], "-", color=c, lw=1.2, label=f"{bd.omega:g} rad/s" if m == 0 else None)
            ax.plot(ph[order], lo[:, m], ":", color=c, lw=1.2)
        Lw = C_response(design, [bd.omega])[0] * bd.nominal
        phL = np.mod(np.degrees(np.angle(Lw)) + 360, 360) - 360
        ax.plot(phL, 20 * np.log10(abs(Lw)), "o", color=c, ms=6, mec="k")
    phL = np.mod(np.degrees(np.angle(L)) + 360, 360) - 360
    ax.plot(phL, 20 * np.log10(np.abs(L)), "k-", lw=1.5, label="L0 = C G_eq,0")
    phG = np.mod(np.degrees(np.angle(tpd.nominal)) + 360, 360) - 360
    ax.plot(phG, 20 * np.log10(np.abs(tpd.nominal)), "k--", lw=0.8, label="G_eq,0 (before shaping)")
    ax.set_xlim(-360, 0)
    ax.set_ylim(-60, 120)
    ax.set_xlabel("open-loop phase (deg)")
    ax.set_ylabel("open-loop magnitude (dB)")
    ax.set_title(f"Fig. 11 analogue: bounds and L0(jw), {loop} loop")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7, ncol=2, loc="upper left")
    written.append(save_figure(fig, out / f"fig11_{loop}_bounds.png"))

    # Fig. 12: tracking bounds and |Phi| over the template.
    wt = np.geomspace(min(qft.frequencies) / 2, min(np.pi / T, 5 * max(qft.frequencies)), 300)
    tpt = make_templates(tuning, eso.omega_o, interval, T, omega=wt, b0=eso.b0, discretization=eso.discretization,
                         feedback=fb)
    C = C_response(design, wt)[:, None]
    Lt = C * tpt.P
    phi = np.abs(Fp_response(design, wt)[:, None] * C * tpt.Py / (1 + Lt))
    fig, ax = plt.subplots(figsize=(7, 4.5))
    ax.semilogx(wt, 20 * np.log10(qft.tracking_upper.magnitude(wt)), "r--", label="delta_4up, eq. (47)")
    ax.semilogx(wt, 20 * np.log10(qft.tracking_lower.magnitude(wt)), "b--", label="delta_4lo, eq. (46)")
    ax.fill_between(wt, 20 * np.log10(phi.min(axis=1)), 20 * np.log10(phi.max(axis=1)), color="k", alpha=0.3,
                    label="|Phi| over the template")
    ax.semilogx(wt, 20 * np.log10(np.abs(Fp_response(design, wt) * C[:, 0] * tpt.nominal_y
                                          / (1 + C[:, 0] * tpt.nominal))), "k-", lw=1, label="|Phi| nominal")
    ax.set_xlabel("w (rad/s)")
    ax.set_ylabel("magnitude (dB)")
    ax.set_title(f"Fig. 12 analogue: tracking, {loop} loop"
                 + ("" if qft.tracking else " (not checked for this loop)"))
    ax.set_ylim(-60, 10)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7, loc="lower left")
    written.append(save_figure(fig, out / f"fig12_{loop}_tracking.png"))
    return written
