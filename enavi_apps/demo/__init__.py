"""``enavi-demo``: the whole pipeline on the synthetic world, from simulation to closed loop."""
