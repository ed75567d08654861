"""The labeling app: ``nistbench label`` in the terminal (``app``) or the browser (``web``), the run shown in the
Rerun viewer (``viewer``), the labels of one run being edited (``session``), what each key does (``bindings``) and
the terminal's key decoding (``keys``), and the review queue of a fitted model's doubtful frames (``review``)."""
