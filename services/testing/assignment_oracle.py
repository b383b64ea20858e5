"""The exhaustive assignment oracle, for the tests and benchmarks (it lives in ``services/assignment/oracle.py``,
where the campaign uses it too)."""

from services.assignment.oracle import OracleResult, exhaustive

__all__ = ["OracleResult", "exhaustive"]
