"""Figure creation and saving shared by the plot modules.

Figures are built on :class:`matplotlib.figure.Figure` directly, not through pyplot: that
needs no GUI backend (works on headless machines and in CI), keeps no global figure state,
and leaves the user's own backend choice (Jupyter, Qt, ...) untouched.
"""

from __future__ import annotations

from pathlib import Path

from matplotlib.figure import Figure

#: Resolution of saved PNGs: sharp in a paper at single-column width.
DPI = 110


def new_figure(**kwargs) -> Figure:
    """A new figure (``figsize=`` etc. as for :class:`matplotlib.figure.Figure`)."""
    return Figure(**kwargs)


def save_figure(fig: Figure, path, *, dpi: int = DPI) -> Path:
    """Lay out ``fig`` tightly and write it to ``path`` (format from the suffix)."""
    fig.tight_layout()
    fig.savefig(path, dpi=dpi)
    return Path(path)
