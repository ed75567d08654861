"""State estimation: the discrete Bayes filter (``filter``); the estimators of the paper build on it."""
