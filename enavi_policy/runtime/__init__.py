"""The policy at run time: model runners, command shaping and ``enavi-policy-node``."""
