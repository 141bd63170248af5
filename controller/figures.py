"""Figures of the HTML pages (session report, progress page): matplotlib without a display, PNGs inline."""
from __future__ import annotations

import base64
import io
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402 - after choosing the backend


def png_base64(fig: Any, dpi: int = 80) -> str:
    """A matplotlib figure as an inline PNG (base64); the figure is closed."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi, bbox_inches="tight")
    plt.close(fig)
    return base64.b64encode(buf.getvalue()).decode()
