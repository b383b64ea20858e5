"""The median / p95 table the micro-benchmarks print (bench_vehicles.py, bench_viz.py)."""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence

import numpy as np


class Table:
    """Rows of (name, median, p95, unit), printed aligned."""

    def __init__(self) -> None:
        self.rows: list[tuple[str, str, str, str]] = []

    def timed(
        self, name: str, fn: Callable[[], object], reps: int, scale: float = 1e6, unit: str = "us"
    ) -> list[float]:
        """Run ``fn`` once to warm up, then ``reps`` times; a row of its times x ``scale`` in ``unit``."""
        fn()
        ts = []
        for _ in range(reps):
            t = time.perf_counter()
            fn()
            ts.append(time.perf_counter() - t)
        self.times(name, np.array(ts) * scale, unit)
        return ts

    def times(self, name: str, values: Sequence[float] | np.ndarray, unit: str) -> None:
        """A row of measurements already taken (in ``unit``)."""
        a = np.asarray(values, dtype=float)
        self.rows.append((name, f"{np.median(a):.3g}", f"{np.percentile(a, 95):.3g}", f"{unit} (n={a.size})"))

    def value(self, name: str, v: float, unit: str) -> None:
        self.rows.append((name, f"{v:.4g}", "", unit))

    def print(self) -> None:
        w = max((len(r[0]) for r in self.rows), default=9)
        print(f"{'benchmark':<{w}}  {'median':>10}  {'p95':>10}  unit")
        for name, med, p95, unit in self.rows:
            print(f"{name:<{w}}  {med:>10}  {p95:>10}  {unit}")
