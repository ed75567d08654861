"""Labels: label sets on disk (``labelset``), agreement between annotators (``agreement``)."""

from nistbench.labels.errors import LabelError
from nistbench.labels.labelset import LabelSet, RunLabels, from_truth, segments_from_frames

__all__ = ["LabelError", "LabelSet", "RunLabels", "from_truth", "segments_from_frames"]
