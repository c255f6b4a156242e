"""The Foxglove layout of ``sinsd view`` and ``replay --mcap`` files, built with the SDK's
``foxglove.layouts`` (``docs/view.md``).

Four tabs, every panel reading the topics of ``sinsd.view.bridge``:

- **Navigation**: the map (every vehicle's ``/P/fix``, the path so far), the 3-D view (body
  axes of ``/P/pose`` in the z-up frame ``P/enu``, following ``P/body``), the health
  indicator (``/P/state.code``), position 1-σ N/E/D and attitude (roll, pitch, yaw);
- **IMU errors**: accelerometer and gyro biases and scale-factor errors, x/y/z;
- **Aiding**: GNSS position and velocity test ratios (rejected above 1), position
  innovations N/E/D with their 1-σ, the NIS and the seconds since the last fused fix;
- **Timing & health**: step time against the budget, the state over time, and the latest
  health payload (every counter).

With several vehicles the map shows all of them, the 3-D view and indicator the first, and
each plot has one series per vehicle (labelled by the prefix's last chunk).

The panels are built with the SDK's typed classes (so every config key is one the app
knows) and written in the Foxglove app's layout-file format, the one *Import from file…*
reads and *Export…* writes (:func:`app_layout`): ``configById`` (panel id ``<type>!<name>``
-> its config, the title as ``foxglovePanelTitle``), ``globalVariables``, ``userNodes``,
``linkedGlobalVariables``, ``playbackConfig`` and ``layout``, the mosaic tree
(``{"direction", "first", "second", "splitPercentage"}`` or a panel id); the tabs are a
``Tab!`` panel whose config lists each tab's mosaic.

``python -m sinsd.view.layout [--prefix P ...] [FILE]`` writes it (default: the committed
``config/foxglove/sinsd-layout.json``, for ``sinsd/uav1``); ``--check`` compares instead.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path
from typing import Any

import foxglove.layouts as fl

from sinsd.view.bridge import frame_ids, topic_root

DEFAULT_PREFIXES = ("sinsd/uav1",)
LAYOUT_FILE = Path(__file__).resolve().parents[2] / "config" / "foxglove" / "sinsd-layout.json"
AXES = ("x", "y", "z")
NED = ("N", "E", "D")
STATE_COLORS = {"0": ("#9e9e9e", "WAIT_INIT"), "1": ("#2196f3", "ALIGNING"),
                "2": ("#4caf50", "RUNNING"), "3": ("#ff9800", "DEGRADED"),
                "4": ("#f44336", "STALE")}


def _name(prefix: str) -> str:
    return prefix.rstrip("/").rsplit("/", 1)[-1]


def _plot(title: str, prefixes: list[str], series: list[tuple[str, str]], *,
          y_label: str) -> fl.PlotPanel:
    """A plot of ``(path under /P, label)`` for each vehicle."""
    paths = [fl.PlotSeries(value=f"{topic_root(p)}/{path}",
                           label=f"{_name(p)} {label}" if len(prefixes) > 1 else label,
                           enabled=True, timestamp_method="receiveTime")
             for p in prefixes for path, label in series]
    return fl.PlotPanel(title=title, config=fl.PlotConfig(paths=paths, show_legend=True,
                                                          y_axis_label=y_label))


def _split(direction: str, *items: tuple[float, object]) -> fl.SplitContainer:
    return fl.SplitContainer(direction=direction,  # type: ignore[arg-type]
                             items=[fl.SplitItem(proportion=w, content=c) for w, c in items])


def layout(prefixes: list[str] | tuple[str, ...] = DEFAULT_PREFIXES) -> fl.Layout:
    """The layout for the vehicles ``prefixes`` (the first one leads the 3-D view)."""
    ps = [p.strip("/") for p in prefixes]
    if not ps:
        raise ValueError("a layout needs at least one vehicle prefix")
    lead = ps[0]
    enu, _ned, body = frame_ids(lead)
    map_panel = fl.MapPanel(title="map", config=fl.MapConfig(
        layer="map", follow_topic=f"{topic_root(lead)}/fix",
        topic_config={f"{topic_root(p)}/fix": fl.MapTopicSettings(history_mode="all")
                      for p in ps}))
    three_d = fl.ThreeDeePanel(title="3-D", config=fl.ThreeDeeConfig(
        fixed_frame=enu, follow_tf=body, follow_mode="follow-position",
        topics={f"{topic_root(p)}/pose": fl.BaseRendererPoseTopicSettings(
            visible=True, type="axis", axis_scale=2.0) for p in ps},
        scene=fl.BaseRendererSceneSettings(transforms=fl.BaseRendererTransforms(
            visible=True, show_label=True))))
    indicator = fl.IndicatorPanel(title="health", config=fl.IndicatorConfig(
        path=f"{topic_root(lead)}/state.code", style="background",
        rules=[fl.IndicatorRule(raw_value=v, operator="=", color=c, label=lbl)
               for v, (c, lbl) in STATE_COLORS.items()],
        fallback_color="#9e9e9e", fallback_label="no data"))
    sigma = _plot("position 1-σ", ps, [(f"nav.position_sigma_m[{i}]", f"σ{n}")
                                       for i, n in enumerate(NED)], y_label="m")
    attitude = _plot("attitude", ps, [(f"nav.euler_deg[{i}]", n)
                                      for i, n in enumerate(("roll", "pitch", "yaw"))],
                     y_label="deg")
    navigation = _split("row", (1.0, map_panel), (1.0, three_d),
                        (1.0, _split("column", (0.4, indicator), (1.0, sigma),
                                     (1.0, attitude))))

    def triple(field: str, label: str) -> list[tuple[str, str]]:
        return [(f"bias.{field}[{i}]", f"{label}{a}") for i, a in enumerate(AXES)]

    errors = _split(
        "column",
        (1.0, _split("row",
                     (1.0, _plot("accelerometer bias", ps, triple("accel_bias_mps2", "b_a"),
                                 y_label="m/s²")),
                     (1.0, _plot("gyro bias", ps, triple("gyro_bias_radps", "b_g"),
                                 y_label="rad/s")))),
        (1.0, _split("row",
                     (1.0, _plot("accelerometer scale factor", ps,
                                 triple("accel_scale", "s_a"), y_label="1")),
                     (1.0, _plot("gyro scale factor", ps, triple("gyro_scale", "s_g"),
                                 y_label="1")))))
    aiding = _split(
        "column",
        (1.0, _split("row",
                     (1.0, _plot("GNSS test ratio (rejected > 1)", ps,
                                 [("innovation/position.test_ratio", "position"),
                                  ("innovation/velocity.test_ratio", "velocity")],
                                 y_label="1")),
                     (1.0, _plot("NIS, its window ratio, since aided", ps,
                                 [("state.nis", "NIS"), ("state.nis_ratio", "NIS ratio"),
                                  ("state.since_aided_s", "since aided s")],
                                 y_label="1, s")))),
        (1.0, _plot("position innovation ± 1-σ", ps,
                    [(f"innovation/position.innovation[{i}]", f"ν{n}")
                     for i, n in enumerate(NED)]
                    + [(f"innovation/position.sigma[{i}]", f"σ{n}")
                       for i, n in enumerate(NED)], y_label="m")))
    health = _split(
        "row",
        (1.0, _split("column",
                     (1.0, _plot("step time", ps, [("timing.step_ms", "step"),
                                                   ("timing.budget_ms", "budget"),
                                                   ("timing.latency_ms", "latency")],
                                 y_label="ms")),
                     (1.0, fl.StateTransitionsPanel(
                         title="state", config=fl.StateTransitionsConfig(paths=[
                             fl.StateTransitionsSeries(value=f"{topic_root(p)}/state.state",
                                                       label=_name(p), enabled=True,
                                                       timestamp_method="receiveTime")
                             for p in ps]))))),
        (1.0, fl.RawMessagesPanel(title="health", config=fl.RawMessagesConfig(
            topic_path=f"{topic_root(lead)}/health", default_expanded=True))))
    return fl.Layout(content=fl.TabContainer(tabs=[
        fl.TabItem(title="Navigation", content=navigation),
        fl.TabItem(title="IMU errors", content=errors),
        fl.TabItem(title="Aiding", content=aiding),
        fl.TabItem(title="Timing & health", content=health),
    ]))


# The SDK's panel type -> the app's panel type (the part of a panel id before "!").
APP_PANEL_TYPES = {"Map": "map", "ThreeDee": "3D"}


class _AppLayout:
    """Converts the SDK's layout tree (``Layout.to_json()``) to the app's layout file."""

    def __init__(self) -> None:
        self.config_by_id: dict[str, dict[str, Any]] = {}

    def _id(self, panel_type: str, title: str) -> str:
        slug = re.sub(r"[^a-z0-9]+", "-", title.lower()).strip("-") or "panel"
        pid, n = f"{panel_type}!{slug}", 1
        while pid in self.config_by_id:
            n += 1
            pid = f"{panel_type}!{slug}-{n}"
        return pid

    def node(self, node: dict[str, Any]) -> str | dict[str, Any]:
        """A panel id, or a mosaic split ``{direction, first, second, splitPercentage}``."""
        kind = node["type"]
        if kind == "panel":
            ptype = APP_PANEL_TYPES.get(node["panelType"], node["panelType"])
            title = node.get("title") or ptype
            pid = self._id(ptype, title)
            self.config_by_id[pid] = {**node.get("config", {}), "foxglovePanelTitle": title}
            return pid
        if kind == "split":
            return self._split(node["direction"], [(i["proportion"], i["content"])
                                                   for i in node["items"]])
        if kind == "tabs":
            tabs = [{"title": t["title"], "layout": self.node(t["content"])}
                    for t in node["tabs"]]
            pid = self._id("Tab", "tabs")
            self.config_by_id[pid] = {"activeTabIdx": node.get("selectedTabIndex", 0),
                                      "tabs": tabs}
            return pid
        raise ValueError(f"layout node type {kind!r} has no app equivalent")

    def _split(self, direction: str,
               items: list[tuple[float, dict[str, Any]]]) -> str | dict[str, Any]:
        # n items -> a right-leaning binary tree: the first item takes p_1 / Σp of the split.
        first = self.node(items[0][1])
        if len(items) == 1:
            return first
        total = sum(w for w, _ in items)
        return {"direction": direction, "first": first,
                "second": self._split(direction, items[1:]),
                "splitPercentage": round(100.0 * items[0][0] / total, 6)}


def app_layout(lay: fl.Layout) -> dict[str, Any]:
    """The SDK layout ``lay`` as the Foxglove app's layout file (see the module docstring)."""
    tree = json.loads(lay.to_json())
    conv = _AppLayout()
    root = conv.node(tree["content"])
    return {"configById": conv.config_by_id,
            "globalVariables": tree.get("variables") or {},
            "userNodes": tree.get("userScripts") or {},
            "linkedGlobalVariables": [],
            "playbackConfig": {"speed": 1.0},
            "layout": root}


def layout_json(prefixes: list[str] | tuple[str, ...] = DEFAULT_PREFIXES) -> str:
    """The layout as the file holds it: the app's format, indented JSON, a final newline."""
    return json.dumps(app_layout(layout(prefixes)), indent=2, ensure_ascii=False) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m sinsd.view.layout",
                                 description="write the sinsd Foxglove layout")
    ap.add_argument("file", nargs="?", default=str(LAYOUT_FILE))
    ap.add_argument("--prefix", action="append", default=[], metavar="P",
                    help="vehicle prefix, repeatable (default sinsd/uav1)")
    ap.add_argument("--check", action="store_true", help="compare with FILE, do not write")
    args = ap.parse_args(argv)
    text = layout_json(args.prefix or DEFAULT_PREFIXES)
    path = Path(args.file)
    if args.check:
        same = path.is_file() and path.read_text(encoding="utf-8") == text
        print(f"{path}: {'up to date' if same else 'differs; regenerate it'}")
        return 0 if same else 1
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text, encoding="utf-8")
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
