"""A sweep from a TOML file and/or command-line options (format: docs/sweep.md).

::

    [sweep]
    title = "..."                # sweep.md's heading
    study_config = "paper.toml"  # base study configuration (relative to this file; default:
                                 # the packaged one)
    runs = 30                    # and seed, duration_s, sensor, filters, particles,
    scenarios = ["accel"]        # models, scenarios: the study's options
    chunk = 50                   # runs per task
    band_m = [28.0, 34.0]        # a horizontal band on the RMSE plots
    band_label = "..."

    [[grid]]                     # filter grid(s): every cell runs the filters (and the CRB)
    gyro_bias_sd = [1e-4, 1e-3]
    [[bound_grid]]               # bound-only grid(s): the CRB alone
    gyro_bias_sd = [1e-5, 3e-5, 1e-4]

``[grid]`` may also be a single table. Unknown keys are errors naming the key.
"""

from __future__ import annotations

import dataclasses
import tomllib
from pathlib import Path
from typing import Any

from sinsd.study.config import StudyConfig, load_config
from sinsd.study.sweep import SweepSpec
from sinsd.study.sweep_grid import parse_grid

SWEEP_KEYS = ("title", "study_config", "runs", "seed", "duration_s", "sensor", "filters",
              "particles", "models", "scenarios", "chunk", "band_m", "band_label")
_STUDY_FIELDS = {"runs": int, "seed": int, "duration_s": float, "sensor": str}


def _tables(doc: dict, name: str) -> list[dict]:
    v = doc.get(name, [])
    if isinstance(v, dict):
        return [v]
    if not isinstance(v, list) or not all(isinstance(t, dict) for t in v):
        raise ValueError(f"[{name}] must be a table or an array of tables ([[{name}]])")
    return v


def _tuple_of(conv: Any, where: str, v: Any) -> tuple:
    if not isinstance(v, list | tuple) or not v:
        raise ValueError(f"{where} must be a non-empty list, got {v!r}")
    return tuple(conv(x) for x in v)


def build_spec(path: str | Path | None = None, *, grids: list[dict] | None = None,
               bound_grids: list[dict] | None = None, options: dict[str, Any] | None = None
               ) -> SweepSpec:
    """The sweep of file ``path`` (optional), with ``grids``/``bound_grids`` (raw mappings,
    e.g. from ``--grid``) replacing the file's and ``options`` (``SWEEP_KEYS``, None = keep)
    overriding its ``[sweep]`` values. Every key is checked here, before any work."""
    doc: dict[str, Any] = {}
    root = Path.cwd()
    if path is not None:
        path = Path(path)
        with open(path, "rb") as fh:
            doc = tomllib.load(fh)
        root = path.parent
        extra = set(doc) - {"sweep", "grid", "bound_grid"}
        if extra:
            raise ValueError(f"{path}: unknown section(s) {', '.join(sorted(extra))}; allowed: "
                             f"sweep, grid, bound_grid")
    sw = dict(doc.get("sweep", {}))
    bad = set(sw) - set(SWEEP_KEYS)
    if bad:
        raise ValueError(f"[sweep]: unknown key(s) {', '.join(sorted(bad))}; allowed: "
                         f"{', '.join(SWEEP_KEYS)}")
    for k, v in (options or {}).items():
        if k not in SWEEP_KEYS:
            raise ValueError(f"sweep option {k!r}; allowed: {', '.join(SWEEP_KEYS)}")
        if v is not None:
            sw[k] = v
    study_path = sw.get("study_config")
    if study_path is not None and not Path(study_path).is_absolute():
        study_path = root / study_path
    base: StudyConfig = load_config(study_path)
    kw: dict[str, Any] = {}
    for k, conv in _STUDY_FIELDS.items():
        if k in sw:
            try:
                kw[k] = conv(sw[k])
            except (TypeError, ValueError):
                raise ValueError(f"[sweep].{k}: {sw[k]!r} is not a {conv.__name__}") from None
    for k in ("filters", "models", "scenarios"):
        if k in sw:
            kw[k] = _tuple_of(str, f"[sweep].{k}", sw[k])
    base = dataclasses.replace(base, **kw)
    base.sensor_errors()  # an unknown table is an error now
    particles = _tuple_of(int, "[sweep].particles", sw["particles"]) \
        if "particles" in sw else None
    band = None
    if "band_m" in sw:
        band = _tuple_of(float, "[sweep].band_m", sw["band_m"])
        if len(band) != 2 or not band[0] < band[1]:
            raise ValueError(f"[sweep].band_m must be [low, high] with low < high, got {band}")
    raw_grids = grids if grids is not None else _tables(doc, "grid")
    raw_bounds = bound_grids if bound_grids is not None else _tables(doc, "bound_grid")
    chunk = int(sw.get("chunk", SweepSpec.chunk))
    return SweepSpec(base=base, grids=tuple(parse_grid(g) for g in raw_grids),
                     bound_grids=tuple(parse_grid(g) for g in raw_bounds),
                     particles=particles, chunk=chunk,
                     band_m=band, band_label=str(sw.get("band_label", "")),
                     title=str(sw.get("title", "sinsd sweep")))
