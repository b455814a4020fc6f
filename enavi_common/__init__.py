"""What every eNavi package shares, and nothing else.

- :mod:`enavi_common.cli`: the command framework: :class:`~enavi_common.cli.EnaviError` (one-line
  failures), the :func:`~enavi_common.cli.command` wrapper of every console script, and
  :func:`~enavi_common.cli.atomic_output` for outputs that must never look complete when they are not;
- :mod:`enavi_common.node_support`: ROS parameters read once into validated dataclasses, and the
  ``main`` of every node (rclpy only when a node runs).

It depends on nothing of eNavi's: every other package may import it, it imports none of them.
"""
