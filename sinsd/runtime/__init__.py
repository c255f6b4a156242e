"""The runtime: samples -> epochs -> filter steps, timed and guarded (``docs/daemon.md``).
No I/O; the clock is injected. ``sinsd.daemon.wiring`` wires it to the sources and the
publisher.

- :mod:`~sinsd.runtime.epochs`: the epoch builder on sensor time.
- :mod:`~sinsd.runtime.init`: initial conditions from the config or a GNSS fix.
- :mod:`~sinsd.runtime.deadline`: the deadline monitor.
- :mod:`~sinsd.runtime.counters`: the counter sink and the typed DEGRADED reasons.
- :mod:`~sinsd.runtime.guard`: what a broken estimate is, and the inflated restart.
- :mod:`~sinsd.runtime.pipeline`: :class:`Runtime`, the health states, :class:`Output`.
- :mod:`~sinsd.runtime.settings`: :class:`Settings` from a loaded ``Config``.
"""

from sinsd.runtime.counters import CounterSink, Reason
from sinsd.runtime.epochs import Epoch, EpochBuilder
from sinsd.runtime.init import InitialConditions, Initializer
from sinsd.runtime.pipeline import (
    ALIGNING,
    DEGRADED,
    RUNNING,
    STALE,
    STATES,
    WAIT_INIT,
    Output,
    Runtime,
    Settings,
)

__all__ = ["ALIGNING", "DEGRADED", "RUNNING", "STALE", "STATES", "WAIT_INIT", "CounterSink",
           "Epoch", "EpochBuilder", "InitialConditions", "Initializer", "Output", "Reason",
           "Runtime", "Settings"]
