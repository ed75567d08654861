"""The labels' error: a label file or set is invalid (format, segments, states), or would overwrite labels.

A module of its own, below the label set (``nistbench.labels.labelset``, which re-exports it) and its edit log
(``nistbench.labels.editlog``): both raise it.
"""

from __future__ import annotations

from nistbench.errors import NistbenchError


class LabelError(NistbenchError):
    """A label file or set is invalid (format, segments, states), or would overwrite labels."""
