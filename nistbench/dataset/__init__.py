"""Datasets: a folder of runs plus a manifest, and the frames table the estimators train on."""

from nistbench.dataset.frames import frames, run_frames
from nistbench.dataset.manifest import Dataset

__all__ = ["Dataset", "frames", "run_frames"]
