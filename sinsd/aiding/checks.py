"""Quality checks of a GNSS receiver before and while it is fused (docs/aiding.md).

Each fix is checked against the thresholds of :class:`GnssCheckLimits`: fix type (3 = 3-D),
satellites used, horizontal, vertical and speed accuracy (1-σ, m and m/s). The receiver is
*trusted* once its fixes have passed every check continuously for ``check_pass_s`` seconds of
fix time; a trusted receiver's fix that fails a check is not fused, and a failing streak that
lasts ``check_pass_s`` withdraws the trust (the pass has to be earned again). A value the
receiver does not report (NaN accuracy, −1 satellites) cannot fail its check; it is counted
as ``unknown.<check>``.

Counters (a plain dict the caller owns): ``checked``, ``passed``, ``failed.<check>`` per
failed check (a fix can fail several), ``unknown.<check>``, ``trusted`` (times trust was
gained), ``untrusted`` (times it was withdrawn).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

CHECKS = ("fix_type", "satellites", "h_acc", "v_acc", "s_acc")


@dataclass(frozen=True, slots=True)
class GnssCheckLimits:
    """Thresholds of the checks: a fix passes with fix type ≥ ``min_fix_type``, satellites ≥
    ``min_satellites``, h_acc ≤ ``max_h_acc_m``, v_acc ≤ ``max_v_acc_m``, s_acc ≤
    ``max_s_acc_mps``; trust after ``check_pass_s`` seconds of passing fixes."""

    min_fix_type: int = 3
    min_satellites: int = 6
    max_h_acc_m: float = 3.0
    max_v_acc_m: float = 5.0
    max_s_acc_mps: float = 0.5
    check_pass_s: float = 10.0


class GnssQuality:
    """The checks' state for one receiver (see the module docstring)."""

    def __init__(self, limits: GnssCheckLimits | None = None,
                 counters: dict[str, int] | None = None) -> None:
        self.limits = limits or GnssCheckLimits()
        self.counters: dict[str, int] = {} if counters is None else counters
        for k in ("checked", "passed", "trusted", "untrusted",
                  *(f"failed.{c}" for c in CHECKS)):
            self.counters.setdefault(k, 0)
        self.trusted = False
        self._pass_since: float | None = None
        self._fail_since: float | None = None
        self.last_failed: tuple[str, ...] = ()

    def failures(self, fix) -> tuple[str, ...]:
        """The checks ``fix`` fails (a :class:`drivers.samples.GnssFix` or alike)."""
        lim, c = self.limits, self.counters
        failed = []

        def check(name: str, value: float, ok: bool) -> None:
            if value is None or (isinstance(value, float) and math.isnan(value)) or (
                    name == "satellites" and value < 0):
                c[f"unknown.{name}"] = c.get(f"unknown.{name}", 0) + 1
            elif not ok:
                failed.append(name)

        check("fix_type", fix.fix_type, fix.fix_type >= lim.min_fix_type)
        check("satellites", fix.satellites, fix.satellites >= lim.min_satellites)
        check("h_acc", fix.h_acc_m, fix.h_acc_m <= lim.max_h_acc_m)
        check("v_acc", fix.v_acc_m, fix.v_acc_m <= lim.max_v_acc_m)
        check("s_acc", fix.vel_acc_mps, fix.vel_acc_mps <= lim.max_s_acc_mps)
        return tuple(failed)

    def offer(self, fix) -> bool:
        """Check one fix (fix times non-decreasing); True when it may be fused: it passes
        every check and the receiver is trusted."""
        c = self.counters
        c["checked"] += 1
        failed = self.failures(fix)
        self.last_failed = failed
        t = float(fix.t_s)
        if failed:
            for name in failed:
                c[f"failed.{name}"] += 1
            self._pass_since = None
            if self._fail_since is None:
                self._fail_since = t
            if self.trusted and t - self._fail_since >= self.limits.check_pass_s:
                self.trusted = False
                c["untrusted"] += 1
            return False
        c["passed"] += 1
        self._fail_since = None
        if self._pass_since is None:
            self._pass_since = t
        if not self.trusted and t - self._pass_since >= self.limits.check_pass_s:
            self.trusted = True
            c["trusted"] += 1
        return self.trusted

    @property
    def pass_time_s(self) -> float | None:
        """Start (fix time, s) of the current run of passing fixes, or None."""
        return self._pass_since
