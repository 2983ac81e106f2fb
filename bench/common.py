"""
What every benchmark shares: the figure record and a timer of repeated work.

A benchmark module has ``run(quick: bool) -> List[Figure]``; :mod:`bench.run` collects them.
"""

from dataclasses import asdict, dataclass
import os
import time
from typing import Callable, Optional

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), '..')
REPORT_CONFIG = os.path.join(ROOT, 'config', 'itandroids_ss.yaml')


@dataclass(frozen=True)
class Figure:
    """One measured figure, with the baseline measured in the same run where there is one."""

    name: str
    value: float
    unit: str
    baseline: Optional[float] = None
    baseline_name: str = ''
    target: str = ''

    def as_dict(self) -> dict:
        """Return the figure as a JSON-ready mapping."""
        return asdict(self)


def calls_per_second(work: Callable[[], None], *, seconds: float = 1.0,
                     batch: int = 100) -> float:
    """Return how many times per second ``work`` runs, timed over about ``seconds``."""
    for _ in range(batch):
        work()
    calls = 0
    start = time.perf_counter()
    while True:
        for _ in range(batch):
            work()
        calls += batch
        elapsed = time.perf_counter() - start
        if elapsed >= seconds:
            return calls / elapsed
