"""Figures without pyplot: the library's plots are drawn on their own
:class:`matplotlib.figure.Figure` with an Agg canvas, so that importing hilmpc neither
chooses nor changes the user's backend (in Jupyter the inline backend keeps working and
shows the figures a notebook asks for) and no figure is left open in pyplot's registry.
"""

from __future__ import annotations

from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

_FIGURE_KEYS = ("figsize", "dpi", "layout", "constrained_layout")


def figure(**kwargs) -> Figure:
    """A new figure (``figsize``, ``dpi``, ``layout``) with an Agg canvas: ``savefig`` and
    animations draw on it whatever pyplot's backend is."""
    fig = Figure(**kwargs)
    FigureCanvasAgg(fig)
    return fig


def subplots(nrows: int = 1, ncols: int = 1, **kwargs):
    """(figure, axes) as :func:`matplotlib.pyplot.subplots` returns them, on a figure of
    :func:`figure` (the figure's keywords go to it, the rest to ``Figure.subplots``)."""
    fig = figure(**{k: kwargs.pop(k) for k in _FIGURE_KEYS if k in kwargs})
    return fig, fig.subplots(nrows, ncols, **kwargs)
