"""Synthetic inputs with known answers, for eNavi's tests and benchmarks (never for the library).

Episodes and streams made here look like the robot's (EVT 3.0 event packets, bags, episode files,
exported policies) but are generated, seeded and small; each module says what a correct consumer
must find in them. Library packages do not import this package (an import-linter contract).
"""
