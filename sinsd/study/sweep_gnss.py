"""The interface between ``sinsd sweep``'s GNSS keys and the GNSS-aided study runs.

The grid keys ``gnss`` (on/off), ``gnss_rate_hz`` and ``gnss_outage_s`` describe a nav-model
cell whose runs carry simulated GNSS fixes (:mod:`sinsd.sim.gnss`) fused by the filters
(:mod:`sinsd.aiding`). The sweep does not simulate or fuse fixes itself: it hands a cell's
chunk of runs to the aided study's runner, found as ``sinsd.study.aided.run_sweep_chunk``
with the signature of :data:`AidedRunner`. When that runner is not present, a grid that
switches GNSS on is rejected before any work starts (:func:`aided_runner`).
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class GnssCell:
    """A cell's GNSS: fix rate (Hz, None = the aided study's default) and the length of one
    outage ending at the end of the run (s, 0 = none)."""

    rate_hz: float | None = None
    outage_s: float = 0.0

    @classmethod
    def from_params(cls, p: dict[str, Any]) -> GnssCell:
        return cls(p.get("gnss_rate_hz"), float(p.get("gnss_outage_s") or 0.0))


# run_sweep_chunk(config: StudyConfig, gnss: GnssCell, specs: tuple[FilterSpec, ...],
#                 scenario: str, run_indices: tuple[int, ...])
#     -> dict[row label, list[RunResult]]   (RunResult of sinsd.study.runner, NED errors)
AidedRunner = Callable[..., dict]

RUNNER_MODULE = "sinsd.study.aided"
RUNNER_NAME = "run_sweep_chunk"


def aided_runner() -> AidedRunner:
    """The aided study's chunk runner; ValueError saying what is missing if there is none."""
    try:
        mod = importlib.import_module(RUNNER_MODULE)
    except ImportError:
        mod = None
    fn = getattr(mod, RUNNER_NAME, None)
    if fn is None:
        raise ValueError(f"sweep grid: gnss=on needs GNSS-aided study runs "
                         f"({RUNNER_MODULE}.{RUNNER_NAME}), which this build does not have; "
                         f"allowed values of gnss here: off")
    return fn
