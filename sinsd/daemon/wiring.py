"""The one place that wires sources -> runtime -> publisher, and handles signals.

    inputs  = Inputs.open(cfg)                     # drivers, from [imu]/[gnss]/[record]
    pub     = Publisher.open(cfg.zenoh, ...)       # Zenoh, from [zenoh]
    runtime = Runtime(settings_from_config(cfg))   # epochs, filter, deadline, health
    loop: items = inputs.poll(0.05); outputs = runtime.feed(items, now) + runtime.tick(now)
          -> payloads -> pub.publish (never blocks) ; status line ; WATCHDOG=1

systemd (``Type=notify``): READY=1 once sources and Zenoh are open; WATCHDOG=1 after an
epoch's step, at most every half ``WATCHDOG_USEC``, so a stalled input stops the pings;
SIGHUP: RELOADING=1, the new file is validated first and a bad one leaves the daemon on the
old configuration, then READY=1; SIGTERM/SIGINT: the running step finishes, STOPPING=1,
sources close (flushing the recorder), Zenoh closes, exit 0.

Signal handlers only set flags; the loop acts on them between polls (a poll waits at most
``POLL_S``), so a step is never interrupted.

Counters: one :class:`~sinsd.runtime.counters.CounterSink` (``Daemon.counters``) shared with
the runtime; it reads the sources' and the publisher's counters (``publish.*``) at each
snapshot and holds the daemon's own (``publish.rejected``, ``reloads.*``). Sources or a
publisher replaced on reload have their final counts folded in, so every counter stays
monotonic. Names: ``docs/counters.md``.
"""

from __future__ import annotations

import json
import logging
import math
import signal
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any

from sinsd.config import Config, ConfigError, load_config
from sinsd.daemon.sdnotify import Notifier, watchdog_interval
from sinsd.runtime.counters import CounterSink
from sinsd.runtime.pipeline import Output, Runtime
from sinsd.runtime.settings import settings_from_config

log = logging.getLogger(__name__)

POLL_S = 0.05
INPUT_SECTIONS = ("imu", "gnss", "record")
PUBLISH_SECTIONS = ("zenoh", "vehicle")


def status_line(out: Output) -> str:
    """One line per epoch: state, filter, position (m, NED), σ (m), step time."""
    head = f"epoch {out.epoch:6d} t={out.t:10.3f} {out.state:<9} {out.filter:<5}"
    if out.x is None:
        return f"{head} (no estimate) samples {out.samples}"
    import numpy as np

    from sinsd.models.nav import ned_covariance

    r = out.x[0:3]
    P = ned_covariance(out.x, out.P) if out.model == "nav" else out.P  # nav: ρ_p is body-frame
    sd = np.sqrt(np.maximum(np.diagonal(P)[0:3], 0.0))
    return (f"{head} pos N {r[0]:9.2f} E {r[1]:9.2f} D {r[2]:8.2f} m  "
            f"σ {sd[0]:7.2f} {sd[1]:7.2f} {sd[2]:7.2f} m  step {out.step_ms:7.2f} ms"
            + ("  OVERRUN" if out.overrun else ""))


class Daemon:
    """Runs one configuration until stopped, a duration passes, or a replay ends.

    ``config_path``: the file reloaded on SIGHUP (None: the embedded default).
    ``status``: where status lines go (None: nowhere). ``estimates``: a file receiving one
    JSON line per epoch with the full state and covariance (exact floats; replay tests).
    ``derive``: applied to every configuration loaded on SIGHUP before it is validated, so a
    command that derived its configuration from a file (``sinsd replay``: the log's source,
    GNSS and sample kind) keeps deriving it the same way after a reload.
    """

    def __init__(self, cfg: Config, *, config_path: str | Path | None = None,
                 duration_s: float | None = None, status: IO[str] | None = None,
                 estimates: IO[str] | None = None, notifier: Notifier | None = None,
                 clock: Callable[[], float] = time.monotonic,
                 derive: Callable[[Config], Config] | None = None) -> None:
        self.cfg = cfg
        self.derive = derive
        self.config_path = config_path
        self.duration_s = duration_s
        self._status_out = status
        self.estimates = estimates
        self.notifier = notifier or Notifier.from_env()
        self.clock = clock
        self._stop = threading.Event()
        self._reload = threading.Event()
        self._wd_interval = watchdog_interval()
        self._wd_last = -1e9
        self.inputs: Any = None
        self.publisher: Any = None
        self.runtime: Runtime | None = None
        self.counters = CounterSink()
        self.counters.declare("publish.rejected", "reloads.ok", "reloads.failed")
        self._init_logged = False

    # --- control -----------------------------------------------------------------------
    def request_stop(self, *_: object) -> None:
        self._stop.set()

    def request_reload(self, *_: object) -> None:
        self._reload.set()

    def install_signals(self) -> None:
        signal.signal(signal.SIGTERM, self.request_stop)
        signal.signal(signal.SIGINT, self.request_stop)
        signal.signal(signal.SIGHUP, self.request_reload)

    # --- wiring --------------------------------------------------------------------------
    def _open_inputs(self, cfg: Config):
        from sinsd.daemon.inputs import Inputs

        return Inputs.open(cfg)

    def _open_publisher(self, cfg: Config):
        from sinsd.publish.zenoh_pub import Publisher

        return Publisher.open(cfg.zenoh, prefix=cfg.prefix, clock=self.clock)

    def run(self) -> int:
        settings = settings_from_config(self.cfg)
        # Inputs first: a log read whole at open (a ULog, a DataFlash log) takes seconds,
        # which the runtime's silence clock must not count as a stale sensor.
        self.inputs = self._open_inputs(self.cfg)
        self.runtime = Runtime(settings, clock=self.clock, counters=self.counters)
        try:
            self.publisher = self._open_publisher(self.cfg)
        except BaseException:
            self.inputs.close()
            raise
        self.counters.attach_source(lambda: self.inputs.counters())
        self.counters.attach(lambda: self.publisher.counters(), prefix="publish.")
        self.notifier.ready(f"running {settings.kind} at {settings.rate_hz:g} Hz, "
                            f"publishing under {self.cfg.prefix}")
        log.info("sinsd running: %s, prefix %s", settings.kind, self.cfg.prefix)
        t_end = None if self.duration_s is None else self.clock() + self.duration_s
        try:
            while not self._stop.is_set():
                if self._reload.is_set():
                    self._reload.clear()
                    self.reload()
                self._once()
                if self.inputs.eof or (t_end is not None and self.clock() >= t_end):
                    break
            # The epochs still waiting for their fixes: out before the publisher closes, so a
            # stopped live run and the replay of its recording end on the same epoch.
            for out in self.runtime.flush():
                self.emit(out)
        finally:
            self.shutdown()
        return 0

    def _once(self) -> None:
        items = self.inputs.poll(POLL_S)
        rt = self.runtime
        now = self.clock()
        for out in rt.feed(items, now):
            self.emit(out)
        # Silence is judged at the poll: a feed whose steps took long (a replay at full
        # speed, slow filter steps) is not a silent sensor.
        for out in rt.flush_if_silent(now):
            self.emit(out)
        h = rt.tick(now)
        if h is not None:
            self.emit(h)

    def emit(self, out: Output) -> None:
        """Publish one output; status line, estimates line and watchdog ping for epochs."""
        from sinsd.publish.build import (
            estimate_payloads,
            health_payload,
            innovations_payload,
            timing_payload,
        )

        pub = self.publisher
        try:
            est = estimate_payloads(out) if out.kind == "epoch" else None
            if est is not None:
                for p in est:
                    pub.publish(p)
            if out.kind == "epoch" and out.x is not None:
                pub.publish(timing_payload(out,
                                           latency_ms=(self.clock() - out.closed_at) * 1e3))
            inn = innovations_payload(out) if out.kind == "epoch" else None
            if inn is not None:
                pub.publish(inn)
            pub.publish(health_payload(out))
        except ValueError as exc:  # a payload the schema refuses: a bug, never a crash
            self.counters.inc("publish.rejected")
            log.error("epoch %d: payload rejected: %s", out.epoch, exc)
        if out.kind != "epoch":
            return
        if not self._init_logged and out.x is not None:
            self._log_initial(out)
        if out.overrun:
            log.warning("epoch %d: step %.1f ms over the %.1f ms budget (%s)", out.epoch,
                        out.step_ms, out.budget_ms, self.runtime.settings.on_overrun)
        now = self.clock()
        if self._wd_interval is not None and now - self._wd_last >= self._wd_interval:
            self.notifier.watchdog()
            self._wd_last = now
        if self._status_out is not None and self.cfg.runtime.status_line:
            try:
                print(status_line(out), file=self._status_out, flush=True)
            except OSError:  # stdout closed (a pipe that went away): keep navigating
                self._status_out = None
        if self.estimates is not None and out.x is not None:
            rec = {"epoch": out.epoch, "t": out.t, "filter": out.filter, "model": out.model,
                   "state": out.state, "x": out.x.tolist(), "P": out.P.ravel().tolist()}
            if out.model == "nav":  # P is in the body-frame tangent; P_ned in NED errors
                from sinsd.models.nav import ned_covariance

                rec["P_ned"] = ned_covariance(out.x, out.P).ravel().tolist()
            self.estimates.write(json.dumps(rec) + "\n")

    def _log_initial(self, out: Output) -> None:
        """Log at INFO, once, where the first estimate's origin and attitude came from."""
        self._init_logged = True
        s = self.runtime.settings
        lat, lon, h = out.origin
        log.info("initialised at t=%.3f s: origin %.7f° %.7f° %.2f m from %s", out.t, lat, lon,
                 h, "the first good GNSS fix" if s.init_mode == "gnss" else "[gnss.config]")
        if out.counters.get("attitude.priors", 0):
            log.info("initialised at t=%.3f s: attitude from the input's attitude priors",
                     out.t)
        else:
            sd = [round(math.degrees(a), 1) for a in s.config_ic.att_sd_rad]
            log.info("initialised at t=%.3f s: attitude from [gnss.config] euler_deg, σ %s deg "
                     "(no attitude prior in the input)", out.t, sd)

    # --- reload and stop -----------------------------------------------------------------
    def reload(self) -> bool:
        """Validate the configuration file again and apply it; on any problem keep the old
        one. True if the new configuration is in force."""
        self.notifier.reloading()
        try:
            new = load_config(self.config_path)
            if self.derive is not None:
                new = self.derive(new)
            settings = settings_from_config(new)
        except (ConfigError, ValueError) as exc:
            self._count_reload("failed")
            log.error("reload rejected, keeping the running configuration: %s", exc)
            self.notifier.ready(f"reload rejected: {exc}".splitlines()[0])
            return False
        old = self.cfg
        try:
            if any(getattr(new, s) != getattr(old, s) for s in (*INPUT_SECTIONS, "sensor")):
                self.inputs.close()
                self.counters.fold(self.inputs.counters())
                try:
                    self.inputs = self._open_inputs(new)
                except Exception:
                    self.inputs = self._open_inputs(old)
                    raise
            if any(getattr(new, s) != getattr(old, s) for s in PUBLISH_SECTIONS):
                self.publisher.close()
                self.counters.fold(self.publisher.counters(), prefix="publish.")
                try:
                    self.publisher = self._open_publisher(new)
                except Exception:
                    self.publisher = self._open_publisher(old)
                    raise
        except Exception as exc:
            self._count_reload("failed")
            log.error("reload could not open the new inputs/outputs, kept the old: %s", exc)
            self.notifier.ready(f"reload failed: {exc}".splitlines()[0])
            return False
        self.runtime.reconfigure(settings)
        self.cfg = new
        self._count_reload("ok")
        log.info("configuration reloaded")
        self.notifier.ready("configuration reloaded")
        return True

    def _count_reload(self, outcome: str) -> None:
        self.counters.inc("reloads." + outcome)

    def shutdown(self) -> None:
        self.notifier.stopping()
        if self.inputs is not None:
            self.inputs.close()
        if self.publisher is not None:
            self.publisher.close(timeout_s=1.0)
        if self.estimates is not None:
            self.estimates.flush()
        self.notifier.close()
