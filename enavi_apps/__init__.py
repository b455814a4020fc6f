"""eNavi's orchestration on top of every package: ``enavi-demo``, ``enavi-replay``, ``enavi-closed-loop``.

These commands run the other packages' commands and nodes together (a whole pipeline, a recorded
episode through the real nodes, the synthetic robot driven by a policy); no library code imports
them.
"""
