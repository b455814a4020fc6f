"""The synchronization commands: ``enavi-convert``, ``enavi-dataset``, ``enavi-calibrate``."""
