"""Stand-ins for the runtime's unit tests: a fake clock, duck-typed samples and fixes, and a
filter wrapper that spends fake time or breaks on demand."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from sinsd.earth import DEFAULT_ORIGIN, earth_rate_ned, normal_gravity
from sinsd.filters import FilterError, make_filter
from sinsd.sensors import TABLE1


class FakeClock:
    """Monotonic seconds that move only when told."""

    def __init__(self, t: float = 100.0) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t

    def advance(self, dt: float) -> None:
        self.t += dt


@dataclass(frozen=True)
class Sample:
    t_s: float
    accel_mps2: np.ndarray
    gyro_radps: np.ndarray
    flags: frozenset = frozenset()


@dataclass(frozen=True)
class Fix:
    lat_deg: float = DEFAULT_ORIGIN.lat_deg
    lon_deg: float = DEFAULT_ORIGIN.lon_deg
    alt_m: float = DEFAULT_ORIGIN.alt_m
    velocity_ned_mps: np.ndarray = field(default_factory=lambda: np.zeros(3))
    h_acc_m: float = 1.5
    v_acc_m: float = 2.5
    vel_acc_mps: float = 0.05
    fix_type: int = 3
    t_s: float = 0.0


def static_reading() -> np.ndarray:
    """Y of a level IMU at rest at Tomsk with Table 1 mean errors, [accel, gyro]."""
    g = float(normal_gravity(math.radians(DEFAULT_ORIGIN.lat_deg), DEFAULT_ORIGIN.alt_m))
    w = earth_rate_ned(math.radians(DEFAULT_ORIGIN.lat_deg))
    s = TABLE1
    acc = (1 + s.accel_scale_mean) * np.array([0.0, 0.0, -g]) + s.accel_bias_mean
    gyr = (1 + s.gyro_scale_mean) * w + s.gyro_bias_mean
    return np.concatenate([acc, gyr])


def samples(t0: float, t1: float, rate: float = 100.0, *, seed: int = 0) -> list[Sample]:
    """Noisy static samples at times k/rate in [t0, t1)."""
    rng = np.random.default_rng(seed)
    y = static_reading()
    ks = np.arange(math.ceil(t0 * rate - 1e-9), math.ceil(t1 * rate - 1e-9))
    out = []
    for k in ks:
        n = rng.standard_normal(6) * np.r_[[TABLE1.accel_noise_sd] * 3,
                                           [TABLE1.gyro_noise_sd] * 3]
        yy = y + n
        out.append(Sample(float(k / rate), yy[:3], yy[3:]))
    return out


class SlowFilter:
    """A real filter whose updates take ``step_s`` of fake time; ``break_at`` = update
    numbers (from 0) at which it returns NaN (``"nan"``) or raises (``"raise"``)."""

    def __init__(self, name: str, model, clock: FakeClock, *, step_s: float = 0.0,
                 break_at: dict[int, str] | None = None) -> None:
        self.inner = make_filter(name, model)
        self.name = name
        self.clock = clock
        self.step_s = step_s
        self.break_at = break_at or {}
        self.updates = 0
        self.seen_R: list[np.ndarray] = []

    def initialize(self, x0, P0, *, rng=None):
        return self.inner.initialize(x0, P0, rng=rng)

    def predict(self, b, dt, *, u=None, rng=None):
        if u is None:
            return self.inner.predict(b, dt, rng=rng)
        # A model with an input (nav, no update): the prediction is the step that is timed
        # and broken, counted in ``updates`` as well.
        self.clock.advance(self.step_s)
        what = self._next()
        return self._broken(self.inner.predict(b, dt, u=u, rng=rng), what)

    def _next(self) -> str | None:
        k = self.updates
        self.updates += 1
        what = self.break_at.get(k)
        if what == "raise":
            raise FilterError("broken on purpose")
        return what

    @staticmethod
    def _broken(b, what):
        if what == "nan":
            x = b.x.copy()
            x[0] = np.nan
            b = type(b)(x, *[getattr(b, f) for f in b.__dataclass_fields__ if f != "x"])
        return b

    def update(self, b, y, R, *, rng=None):
        self.clock.advance(self.step_s)
        self.seen_R.append(R)
        what = self._next()
        b, d = self.inner.update(b, y, R, rng=rng)
        return self._broken(b, what), d

    def mean_cov(self, b):
        return self.inner.mean_cov(b)
