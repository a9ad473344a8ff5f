"""What the plot tests read off a matplotlib figure."""

from __future__ import annotations

import io

from matplotlib.figure import Figure


def png(fig: Figure) -> bytes:
    """The figure as PNG bytes (no Software tag), to compare with a written file."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", metadata={"Software": None})
    return buf.getvalue()


def legend(ax) -> list[str]:
    """The texts of an axes' legend, in order."""
    return [t.get_text() for t in ax.get_legend().get_texts()]
