"""Writing matplotlib figures the same way everywhere (results pages, reports, demo)."""

from __future__ import annotations

from pathlib import Path
from typing import Any


def pyplot() -> Any:
    """``matplotlib.pyplot`` on the file-only Agg backend (no display needed), imported on first use."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig: Any, path: str | Path, title: str | None = None, dpi: int = 110) -> None:
    """Give ``fig`` its title, lay it out, write it to ``path`` (PNG by suffix) and free it.

    :param fig: a ``matplotlib.figure.Figure``
    :param path: output file
    :param title: figure title (``fig.suptitle``), none if ``None``
    :param dpi: resolution of the written image
    """
    import matplotlib.pyplot as plt

    if title is not None:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
