"""Training and evaluation: the episode dataset, ``enavi-train`` and ``enavi-eval``."""
