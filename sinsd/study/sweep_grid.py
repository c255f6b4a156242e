"""The grid of ``sinsd sweep``: keys, parsing, validation and cells.

A grid maps keys to lists of values; its cells are the Cartesian product. A sweep has one or
more filter grids (every cell runs the filters and gets the CRB) and optional bound grids
(cells that only get the CRB, cheap enough for a dense grid); the union of their cells,
duplicates removed, is the sweep. A cell's ``params`` hold the value of every key swept
anywhere in the sweep (the base configuration's value where its own grid does not set it), so
cells from different grids that describe the same configuration are the same cell.

Every key is checked before any work starts (:func:`parse_grid`): an unknown key, an empty
list or a value out of range raises ``ValueError`` naming the key and the allowed values.
The keys, their ranges and what they change are in :data:`KEYS` (docs/sweep.md).
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from sinsd.study.config import MODELS, StudyConfig

GNSS_KEYS = ("gnss", "gnss_rate_hz", "gnss_outage_s")


@dataclass(frozen=True)
class Key:
    """One grid key: its value type, what is allowed (text for errors), a range check and
    where it goes in the study configuration."""

    name: str
    kind: str  # "float", "int", "str", "set", "bool"
    allowed: str
    check: Callable[[Any], bool]
    doc: str


def _rng(lo: float, hi: float, lo_open: bool = True) -> Callable[[Any], bool]:
    def ok(v: Any) -> bool:
        return math.isfinite(v) and (v > lo if lo_open else v >= lo) and v <= hi
    return ok


def _scenario_names() -> tuple[str, ...]:
    from sinsd.sim.truth import SCENARIO_NAMES

    return tuple(SCENARIO_NAMES)


def _filter_names() -> tuple[str, ...]:
    from sinsd.filters.registry import REGISTRY

    return tuple(REGISTRY)


_SENSOR_RANGES = {
    "accel_noise_sd": (0.0, 10.0, "m/s², white noise per epoch sample"),
    "gyro_noise_sd": (0.0, 1.0, "rad/s, white noise"),
    "accel_scale_sd": (0.0, 0.5, "accelerometer scale-factor SD"),
    "gyro_scale_sd": (0.0, 0.5, "gyro scale-factor SD"),
    "accel_bias_sd": (0.0, 10.0, "m/s², accelerometer bias SD"),
    "gyro_bias_sd": (0.0, 1.0, "rad/s, gyro bias SD"),
}
_SENSOR_MEANS = {
    "accel_scale_mean": (0.5, "accelerometer scale factor, mean"),
    "gyro_scale_mean": (0.5, "gyro scale factor, mean"),
    "accel_bias_mean": (10.0, "m/s², accelerometer bias, mean"),
    "gyro_bias_mean": (1.0, "rad/s, gyro bias, mean"),
}


def _build_keys() -> dict[str, Key]:
    keys: dict[str, Key] = {}
    for k, (lo, hi, doc) in _SENSOR_RANGES.items():
        keys[k] = Key(k, "float", f"a number in ({lo:g}, {hi:g}]", _rng(lo, hi), doc)
    for k, (hi, doc) in _SENSOR_MEANS.items():
        keys[k] = Key(k, "float", f"a number in [-{hi:g}, {hi:g}]",
                      lambda v, hi=hi: math.isfinite(v) and abs(v) <= hi, doc)
    for k in ("tau_scale_s", "tau_bias_s"):
        keys[k] = Key(k, "float", "a number in (0, 1e9] s", _rng(0.0, 1e9),
                      "s, Gauss–Markov correlation time")
    keys["att_sd_deg"] = Key("att_sd_deg", "float", "a number in (0, 90] deg", _rng(0, 90),
                             "deg, initial attitude error SD per axis")
    keys["vel_sd_mps"] = Key("vel_sd_mps", "float", "a number in (0, 1000] m/s",
                             _rng(0, 1000), "m/s, initial velocity error SD per axis")
    keys["pos_sd_m"] = Key("pos_sd_m", "float", "a number in (0, 1e5] m", _rng(0, 1e5),
                           "m, initial position error SD, every axis")
    keys["duration_s"] = Key("duration_s", "float", "a number in (0, 3600] s",
                             _rng(0, 3600), "s, length of a run")
    keys["sensor"] = Key("sensor", "str", "table1, table2",
                         lambda v: v in ("table1", "table2"), "the paper's sensor table")
    keys["scenario"] = Key("scenario", "str", "one of the truth scenarios",
                           lambda v: v in _scenario_names(), "sinsd.sim.truth")
    keys["model"] = Key("model", "str", ", ".join(MODELS), lambda v: v in MODELS,
                        "the model the filters run on")
    keys["filters"] = Key("filters", "set", "registered filter names joined by '+'",
                          lambda v: len(v) > 0 and all(f in _filter_names() for f in v),
                          "the filter set of the cell")
    keys["particles"] = Key("particles", "int", "an integer in [2, 100000]",
                            lambda v: 2 <= v <= 100000, "N of every particle filter")
    keys["gnss"] = Key("gnss", "bool", "on, off", lambda v: isinstance(v, bool),
                       "GNSS aiding (nav model)")
    keys["gnss_rate_hz"] = Key("gnss_rate_hz", "float", "a number in (0, 100] Hz",
                               _rng(0, 100), "Hz, GNSS fix rate (nav model, gnss on)")
    keys["gnss_outage_s"] = Key("gnss_outage_s", "float", "a number in [0, 3600] s",
                                _rng(0, 3600, lo_open=False),
                                "s, GNSS outage at the end of the run (nav model, gnss on)")
    return keys


KEYS: dict[str, Key] = _build_keys()
SENSOR_KEYS = (*_SENSOR_RANGES, *_SENSOR_MEANS, "tau_scale_s", "tau_bias_s")


def _allowed(key: Key) -> str:
    if key.name == "scenario":
        return ", ".join(_scenario_names())
    if key.name == "filters":
        return f"{key.allowed}: {', '.join(_filter_names())}"
    return key.allowed


def _convert(key: Key, raw: Any) -> Any:
    """One grid value of ``key`` from TOML or command-line text; ValueError if unreadable."""
    if key.kind == "float":
        if isinstance(raw, bool):
            raise ValueError
        return float(raw)
    if key.kind == "int":
        if isinstance(raw, bool) or (isinstance(raw, float) and not raw.is_integer()):
            raise ValueError
        return int(raw)
    if key.kind == "bool":
        if isinstance(raw, bool):
            return raw
        text = str(raw).strip().lower()
        if text in ("on", "true", "yes", "1"):
            return True
        if text in ("off", "false", "no", "0"):
            return False
        raise ValueError
    if key.kind == "set":
        items = raw if isinstance(raw, list | tuple) else str(raw).split("+")
        return tuple(sorted({str(s).strip() for s in items if str(s).strip()},
                            key=_filter_order))
    return str(raw).strip()


def _filter_order(name: str) -> tuple[int, str]:
    names = _filter_names()
    return (names.index(name) if name in names else len(names), name)


def parse_value(name: str, raw: Any) -> Any:
    """Check and convert one value of key ``name``."""
    key = KEYS.get(name)
    if key is None:
        raise ValueError(f"sweep grid: unknown key {name!r}; allowed keys: "
                         f"{', '.join(KEYS)}")
    try:
        v = _convert(key, raw)
    except (TypeError, ValueError):
        raise ValueError(f"sweep grid: {name}={raw!r} is not {_allowed(key)}") from None
    if not key.check(v):
        raise ValueError(f"sweep grid: {name}={raw!r} is out of range; allowed values: "
                         f"{_allowed(key)}")
    return v


def parse_grid(grid: Mapping[str, Any]) -> dict[str, tuple]:
    """A checked grid ``{key: (v1, v2, ...)}`` from a TOML table or ``--grid`` pairs."""
    out: dict[str, tuple] = {}
    if not grid:
        raise ValueError("sweep grid: empty grid; give at least one KEY=V1,V2,... "
                         f"(allowed keys: {', '.join(KEYS)})")
    for name, raw in grid.items():
        values = raw if isinstance(raw, list | tuple) else [raw]
        if len(values) == 0:
            raise ValueError(f"sweep grid: {name} has an empty list of values; allowed "
                             f"values: {_allowed(KEYS[name]) if name in KEYS else '?'}")
        parsed = tuple(parse_value(name, v) for v in values)
        if len(set(parsed)) != len(parsed):
            raise ValueError(f"sweep grid: {name} lists a value twice: {list(values)!r}")
        out[name] = parsed
    return out


def cli_grid(items: Sequence[str]) -> dict[str, list[str]]:
    """``["gyro_bias_sd=1e-4,1e-3", "filters=ekf+sckf,ukf"]`` → ``{key: [text, ...]}``
    (checked by :func:`parse_grid`)."""
    raw: dict[str, list[str]] = {}
    for item in items:
        name, sep, values = item.partition("=")
        name = name.strip()
        if not sep or not name:
            raise ValueError(f"--grid {item!r}: expected KEY=V1,V2,... (allowed keys: "
                             f"{', '.join(KEYS)})")
        if name in raw:
            raise ValueError(f"--grid: key {name!r} given twice")
        raw[name] = [v.strip() for v in values.split(",") if v.strip()]
    return raw


# ------------------------------------------------------------------ cells
def base_value(config: StudyConfig, name: str) -> Any:
    """The value key ``name`` has in ``config`` (what a cell gets when no grid sets it)."""
    if name in SENSOR_KEYS:
        return float(getattr(config.sensor_errors(), name))
    if name == "att_sd_deg":
        return float(config.ic.att_sd_deg)
    if name == "vel_sd_mps":
        return float(config.ic.vel_sd_mps)
    if name == "pos_sd_m":
        return float(config.ic.pos_sd_m[0]) if len(set(config.ic.pos_sd_m)) == 1 else \
            tuple(config.ic.pos_sd_m)
    if name == "duration_s":
        return float(config.duration_s)
    if name == "sensor":
        return config.sensor
    if name == "scenario":
        return config.scenarios[0] if len(config.scenarios) == 1 else None
    if name == "model":
        return config.models[0] if len(config.models) == 1 else None
    if name == "filters":
        return tuple(config.filters)
    if name == "particles":
        return None
    if name == "gnss":
        return False
    return None


@dataclass(frozen=True)
class Cell:
    """One configuration of the sweep: ``params`` (every swept key) and whether only the
    CRB is computed."""

    params: tuple[tuple[str, Any], ...]
    bound_only: bool

    @property
    def p(self) -> dict[str, Any]:
        return dict(self.params)

    @property
    def cell_id(self) -> str:
        """12 hex digits of SHA-1 of the canonical parameters (stable across sessions)."""
        return cell_id(self.p)


def _jsonable(v: Any) -> Any:
    return list(v) if isinstance(v, tuple) else v


def cell_id(params: Mapping[str, Any]) -> str:
    text = json.dumps({k: _jsonable(v) for k, v in sorted(params.items())},
                      sort_keys=True, separators=(",", ":"))
    return hashlib.sha1(text.encode()).hexdigest()[:12]


def expand(config: StudyConfig, grids: Sequence[Mapping[str, tuple]],
           bound_grids: Sequence[Mapping[str, tuple]] = ()) -> list[Cell]:
    """Cells of the sweep in grid order; scenario and model, when no grid sets them, expand
    over the base configuration's lists. Filter cells win over bound-only duplicates."""
    keys: list[str] = []
    for g in (*grids, *bound_grids):
        keys += [k for k in g if k not in keys]
    for k in ("model", "scenario"):
        if k not in keys:
            keys.append(k)
    implicit = {"scenario": tuple(config.scenarios), "model": tuple(config.models)}
    cells: dict[tuple, Cell] = {}
    for bound_only, group in ((False, grids), (True, bound_grids)):
        for g in group:
            axes = [g[k] if k in g else implicit.get(k, (base_value(config, k),))
                    for k in keys]
            for combo in itertools.product(*axes):
                params = tuple(zip(keys, combo, strict=True))
                if params in cells:
                    continue
                cells[params] = Cell(params, bound_only)
    return list(cells.values())


def swept_keys(cells: Sequence[Cell]) -> list[str]:
    """Keys whose value differs between cells."""
    if not cells:
        return []
    names = [k for k, _ in cells[0].params]
    return [k for k in names if len({repr(c.p[k]) for c in cells}) > 1]


def cell_config(base: StudyConfig, cell: Cell, runs: int | None = None) -> StudyConfig:
    """The study configuration of one cell (one scenario, one model)."""
    p = cell.p
    kw: dict[str, Any] = {"scenarios": (p["scenario"],), "models": (p["model"],)}
    if runs is not None:
        kw["runs"] = runs
    sensor = p.get("sensor", base.sensor)
    kw["sensor"] = sensor
    over = {k: p[k] for k in SENSOR_KEYS if k in p and k not in ("tau_scale_s", "tau_bias_s")}
    if over:
        tables = dict(base.tables)
        tables[sensor] = dataclasses.replace(tables[sensor], **over)
        kw["tables"] = tables
    for k in ("tau_scale_s", "tau_bias_s"):
        if k in p:
            kw[k] = p[k]
    ic = base.ic
    if "att_sd_deg" in p:
        ic = dataclasses.replace(ic, att_sd_deg=p["att_sd_deg"])
    if "vel_sd_mps" in p:
        ic = dataclasses.replace(ic, vel_sd_mps=p["vel_sd_mps"])
    if "pos_sd_m" in p:
        v = p["pos_sd_m"]
        ic = dataclasses.replace(ic, pos_sd_m=tuple(v) if isinstance(v, tuple) else (v,) * 3)
    kw["ic"] = ic
    if "duration_s" in p:
        kw["duration_s"] = p["duration_s"]
    if "filters" in p:
        kw["filters"] = tuple(p["filters"])
    if p.get("particles") is not None:
        names = set(base.particles) | set(kw.get("filters", base.filters))
        kw["particles"] = {f: (p["particles"],) for f in names}
    return dataclasses.replace(base, **kw)


def check_cells(base: StudyConfig, cells: Sequence[Cell]) -> None:
    """Combinations that cannot run, rejected before any work starts: GNSS keys outside the
    nav model, GNSS keys without the aided study's runner, an outage longer than the run."""
    for c in cells:
        p = c.p
        gnss_on = bool(p.get("gnss"))
        uses = [k for k in ("gnss_rate_hz", "gnss_outage_s") if p.get(k) is not None]
        if uses and not gnss_on:
            raise ValueError(f"sweep grid: {', '.join(uses)} need gnss=on (cell {p})")
        if gnss_on and p["model"] != "nav":
            raise ValueError(f"sweep grid: gnss=on needs model=nav (allowed values of "
                             f"model with gnss: nav); cell {p}")
        dur = p.get("duration_s", base.duration_s)
        if (p.get("gnss_outage_s") or 0.0) >= dur:
            raise ValueError(f"sweep grid: gnss_outage_s={p['gnss_outage_s']} must be "
                             f"shorter than the run (duration_s={dur})")
        if gnss_on:
            from sinsd.study.sweep_gnss import aided_runner

            aided_runner()  # raises with what is missing
        cell_config(base, c)  # StudyConfig's own checks
