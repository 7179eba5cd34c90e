"""PNG figures (matplotlib is the optional ``plot`` extra; imported lazily, Agg backend).

:func:`pyplot` is the one place that imports matplotlib; callers catch
:class:`PlotsUnavailable` and say so instead of failing the run.
"""
from __future__ import annotations

import pathlib

__all__ = ["PlotsUnavailable", "pyplot", "save_figure"]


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
