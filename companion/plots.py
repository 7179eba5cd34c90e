"""PNG figures (matplotlib is the optional ``plot`` extra; imported lazily, Agg backend).

:func:`pyplot` is the one place that imports matplotlib; callers catch
:class:`PlotsUnavailable` and say so instead of failing the run.
"""
from __future__ import annotations

import pathlib

__all__ = ["PlotsUnavailable", "pyplot", "plot_experiment", "save_figure"]


class PlotsUnavailable(RuntimeError):
    pass


def pyplot():
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        raise PlotsUnavailable("matplotlib is not installed; install the 'plot' extra "
                               "(pip install 'adrc-sitl[plot]') for PNG figures") from None
    return plt


def save_figure(fig, path: pathlib.Path, title: str | None = None) -> pathlib.Path:
    """Title, lay out, write as PNG and release a figure."""
    import matplotlib.pyplot as plt
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return pathlib.Path(path)


def plot_experiment(runs, out_dir: pathlib.Path, name: str) -> list[pathlib.Path]:
    """Analogues of the paper's Fig. 13-19 for one experiment: position loops, attitude loops, 3D path."""
    plt = pyplot()
    out_dir = pathlib.Path(out_dir)
    written = []
    fig, axes = plt.subplots(3, 1, figsize=(8, 8), sharex=True)
    for i, (ax, lab) in enumerate(zip(axes, ("x (m)", "y (m)", "z (m)"))):
        ax.plot(runs[0].t, runs[0].reference[:, i], "k--", lw=1.2, label="reference")
        for r in runs:
            ax.plot(r.t, r.state[:, i], lw=1.0, label=r.label)
        ax.set_ylabel(lab)
        ax.grid(True, alpha=0.3)
    axes[0].legend(loc="upper right", fontsize=8)
    axes[-1].set_xlabel("t (s)")
    written.append(save_figure(fig, out_dir / f"{name}_position.png", f"{name}: position loops (paper frame, z up)"))

    fig, axes = plt.subplots(3, 1, figsize=(8, 8), sharex=True)
    for i, (ax, lab) in enumerate(zip(axes, ("phi (rad)", "theta (rad)", "psi (rad)"))):
        for r in runs:
            line, = ax.plot(r.t, r.state[:, 3 + i], lw=1.0, label=r.label)
            if i < 2:
                ax.plot(r.t, r.command[:, 4 + i], ":", lw=0.8, color=line.get_color())
        if i == 2:
            ax.plot(runs[0].t, runs[0].reference[:, 3], "k--", lw=1.2, label="reference")
        ax.set_ylabel(lab)
        ax.grid(True, alpha=0.3)
    axes[0].legend(loc="upper right", fontsize=8)
    axes[-1].set_xlabel("t (s)  (dotted: desired roll/pitch from eq. (5)-(6))")
    written.append(save_figure(fig, out_dir / f"{name}_attitude.png", f"{name}: attitude loops"))

    if runs[0].config.reference.kind == "circle":
        fig = plt.figure(figsize=(7, 6))
        ax = fig.add_subplot(projection="3d")
        ax.plot(runs[0].reference[:, 0], runs[0].reference[:, 1], runs[0].reference[:, 2], "k--", lw=1.2,
                label="reference")
        for r in runs:
            ax.plot(r.state[:, 0], r.state[:, 1], r.state[:, 2], lw=1.0, label=r.label)
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.set_zlabel("z (m)")
        ax.legend(fontsize=8)
        written.append(save_figure(fig, out_dir / f"{name}_3d.png", f"{name}: 3D trajectory"))
    return written
