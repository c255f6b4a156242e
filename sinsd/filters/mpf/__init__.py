"""The marginalised particle filter (docs/mpf.md): the filter, its belief, the partition,
the moves, and the model structures it exploits."""

from sinsd.filters.mpf.belief import MixtureBelief
from sinsd.filters.mpf.filter import MPF
from sinsd.filters.mpf.partition import Partition

__all__ = ["MPF", "MixtureBelief", "Partition"]
