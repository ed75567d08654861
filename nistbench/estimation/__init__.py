"""State estimation: the estimator API and registry (``base``), the discrete Bayes filter (``filter``), causal
motion/force features (``features``), and the methods: ``manual`` (Manual) and ``pred`` (Pred-MF)."""
