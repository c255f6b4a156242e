"""Which states the MPF carries as particles and which as a Kalman filter per particle."""

from __future__ import annotations

from dataclasses import dataclass


def indices(*blocks: slice) -> tuple[int, ...]:
    """The state indices of ``blocks``, in order."""
    return tuple(i for b in blocks for i in range(b.start, b.stop))


@dataclass(frozen=True)
class Partition:
    """Which state indices are particles (``nonlinear``, xⁿ) and which a per-particle KF
    (``linear``, xˡ). ``static`` ⊂ ``nonlinear`` are the near-static components that get the
    pCN move after resampling; each group in ``unit_norm`` (the quaternion) is a unit vector
    whose covariance is kept in its tangent plane."""

    nonlinear: tuple[int, ...]
    linear: tuple[int, ...]
    static: tuple[int, ...] = ()
    unit_norm: tuple[tuple[int, ...], ...] = ()

    def __post_init__(self) -> None:
        both = set(self.nonlinear) | set(self.linear)
        if set(self.nonlinear) & set(self.linear) or len(both) != len(self.nonlinear) + len(
                self.linear):
            raise ValueError("partition: nonlinear and linear indices must be disjoint")
        if not set(self.static) <= set(self.nonlinear):
            raise ValueError("partition: static indices must be nonlinear (particle) indices")

    @property
    def n(self) -> int:
        return len(self.nonlinear) + len(self.linear)
