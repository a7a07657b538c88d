"""Offline commands on top of everything: replay, experiments, analysis, bench, soak,
the demo inputs and the local launcher they share."""
