"""eNavi's benchmarks, one module per area, run through ``enavi-bench SUBCOMMAND``.

Benchmarks measure; they are not tests and assert nothing about speed. Each prints Markdown tables
with the machine and load they ran on. Library packages do not import this package.
"""
