"""Shared plotting set-up: matplotlib on the Agg backend (no display), figures to PNG bytes."""

from __future__ import annotations

import io

import matplotlib

matplotlib.use("Agg")  # headless: reports are built on machines without a display
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402


def figure_png(fig: Figure, dpi: int = 110) -> bytes:
    """The figure as PNG bytes; closes it (the report embeds the bytes)."""
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=dpi)
    plt.close(fig)
    return buffer.getvalue()


__all__ = ["plt", "Figure", "figure_png"]
