"""What every report renders with: Markdown tables and PNG figures, written atomically."""

from __future__ import annotations

import io
from pathlib import Path

import pandas as pd

from nistbench.atomic import write_atomic


def markdown_table(df: pd.DataFrame, floatfmt: str) -> str:
    """``df`` as a Markdown table; floats formatted with ``floatfmt`` (e.g. ``".3f"``)."""
    head = "| " + " | ".join(map(str, df.columns)) + " |"
    sep = "|" + "|".join("---" for _ in df.columns) + "|"
    body = ["| " + " | ".join(format(v, floatfmt) if isinstance(v, float) else str(v) for v in row) + " |"
            for row in df.itertuples(index=False)]
    return "\n".join([head, sep, *body]) + "\n"


def save_figure(fig, path: Path) -> None:
    """A matplotlib figure as a PNG (110 dpi, tight layout), then closed."""
    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    fig.tight_layout()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    write_atomic(path, buf.getvalue())
