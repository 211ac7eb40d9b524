"""Experiments over many runs: campaigns of a protocol (``pbrl campaign``), their statistics and
report (``pbrl report``). The top layer: it uses recipes (training), deploy (evaluation) and
plotting; nothing below imports it."""
