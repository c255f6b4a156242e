"""The deadline monitor (``docs/daemon.md``): each step's compute time against a budget.

The clock is injected (monotonic seconds). The monitor only measures and counts; what an
overrun *does* (``warn`` | ``skip`` | ``fallback``) is decided by the pipeline, which reads
``policy`` from here so a reload changes both at once.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

POLICIES = ("warn", "skip", "fallback")


@dataclass
class DeadlineMonitor:
    """``budget_ms``: allowed compute per step; ``policy``: one of ``POLICIES``."""

    budget_ms: float
    policy: str
    clock: Callable[[], float]
    overruns_total: int = 0

    def __post_init__(self) -> None:
        if self.policy not in POLICIES:
            raise ValueError(f"unknown overrun policy {self.policy!r}; expected one of: "
                             f"{', '.join(POLICIES)}")
        if not self.budget_ms > 0:
            raise ValueError("budget_ms must be > 0")

    def start(self) -> float:
        return self.clock()

    def elapsed_ms(self, t0: float) -> float:
        return max(0.0, (self.clock() - t0) * 1e3)

    def over(self, elapsed_ms: float) -> bool:
        return elapsed_ms > self.budget_ms

    def record(self, step_ms: float) -> bool:
        """Account one finished step; True (and counted) if it overran."""
        if step_ms > self.budget_ms:
            self.overruns_total += 1
            return True
        return False
