"""Inputs with known answers for the tests and the benchmarks: simulated scans, synthetic assignment instances,
and the exhaustive oracle of the assignment MILP.

Nothing in ``schemas``, ``services`` or ``agents`` imports this package (``tests/test_layers.py`` checks).
"""
