"""State estimation: the estimator API and registry (``base``), the discrete Bayes filter (``filter``), the inputs
(``features``: causal motion/force features; ``backbone``, ``simclr``, ``embeddings``: the frozen image backbone,
its SimCLR pretraining and the cached embeddings), the parts of Pred (``predicates``: masked logistic
regressions; ``observation``: the GMM observation model), the learned baselines' encoders and training loop
(``encoders``, ``training``), and the methods: ``pred`` (Pred, Pred-MF, Pred-Image), ``state`` (State, State-MF,
State-Image, State-HF), ``histogram_filter`` (Filter, Filter-HF), ``manual`` (Manual)."""
