"""State estimation: the estimator contract (``base``), the methods by name (``registry``), saved estimators
(``persist``), what a method is given (``inputs``: labelled frames and image embeddings), the discrete Bayes
filter (``bayes_filter``), the inputs' parts (``features``: causal motion/force features; ``backbone``,
``simclr``, ``embeddings``: the frozen image backbone, its SimCLR training and the cached embeddings), the parts
of Pred (``predicates``: masked logistic regressions; ``observation``: the GMM observation model), the learned
baselines' encoders and training loop (``encoders``, ``training``), and the methods: ``pred`` (Pred, Pred-MF,
Pred-Image), ``state_classifier`` (State, State-MF, State-Image, State-HF), ``histogram_filter`` (Filter,
Filter-HF), ``manual`` (Manual); ``fitting`` fits one on a labelled dataset."""
