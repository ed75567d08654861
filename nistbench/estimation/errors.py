"""The estimators' error: an estimator cannot fit or predict on the frames it was given, a saved estimator does
not load, or an image backbone cannot be read.

A module of its own, below the estimator API (``nistbench.estimation.base``, which re-exports it): the image
backbone raises it, and what the backbone imports is part of every image embedding's cache key
(``nistbench.estimation.embeddings``).
"""

from __future__ import annotations

from nistbench.errors import NistbenchError


class EstimatorError(NistbenchError):
    """An estimator cannot fit or predict on the frames it was given, or a saved estimator does not load."""
