"""The committed Foxglove layout: regenerated from ``sinsd.view.layout`` it is unchanged, it
is in the app's import format (``configById`` + mosaic tree), and every message path its
panels read names a topic the bridge advertises and a field of that topic's schema."""

from __future__ import annotations

import json
import re

import foxglove

from sinsd.view.bridge import FoxgloveBridge
from sinsd.view.layout import LAYOUT_FILE, layout_json, main

PREFIX = "sinsd/uav1"


def _strings(obj) -> list[str]:
    if isinstance(obj, dict):
        return [s for k, v in obj.items() for s in _strings(k) + _strings(v)]
    if isinstance(obj, list):
        return [s for v in obj for s in _strings(v)]
    return [obj] if isinstance(obj, str) else []


def test_committed_layout_is_the_generated_one() -> None:
    assert LAYOUT_FILE.read_text(encoding="utf-8") == layout_json()
    assert main(["--check", str(LAYOUT_FILE)]) == 0


PANEL_ID = re.compile(r"^(map|3D|Plot|Indicator|StateTransitions|RawMessages|Tab)![a-z0-9-]+$")


def _leaves(node, out: list[str]) -> list[str]:
    """The panel ids of a mosaic tree (a panel id or {direction, first, second, ...})."""
    if isinstance(node, str):
        out.append(node)
    else:
        assert node["direction"] in ("row", "column") and 0 < node["splitPercentage"] < 100
        _leaves(node["first"], out)
        _leaves(node["second"], out)
    return out


def test_layout_is_in_the_apps_import_format() -> None:
    lay = json.loads(LAYOUT_FILE.read_text())
    assert set(lay) >= {"configById", "globalVariables", "userNodes", "playbackConfig", "layout"}
    configs = lay["configById"]
    assert all(PANEL_ID.match(pid) for pid in configs), list(configs)
    root = _leaves(lay["layout"], [])
    assert root == ["Tab!tabs"]
    tabs = configs["Tab!tabs"]["tabs"]
    assert [t["title"] for t in tabs] == ["Navigation", "IMU errors", "Aiding",
                                          "Timing & health"]
    placed = root + [pid for t in tabs for pid in _leaves(t["layout"], [])]
    assert sorted(placed) == sorted(configs)  # every panel placed once, none missing
    kinds = {pid.split("!")[0] for pid in placed}
    assert kinds == {"map", "3D", "Plot", "Indicator", "StateTransitions", "RawMessages", "Tab"}
    plots = [c for pid, c in configs.items() if pid.startswith("Plot!")]
    assert all(s["enabled"] and s["timestampMethod"] == "receiveTime"
               for c in plots for s in c["paths"])
    assert configs["3D!3-d"]["followTf"] == f"{PREFIX}/body"
    assert configs["map!map"]["followTopic"] == f"/{PREFIX}/fix"


def test_every_path_of_the_layout_is_a_topic_and_field_the_bridge_serves() -> None:
    bridge = FoxgloveBridge(foxglove.Context())
    channels = {c.topic(): c for c in bridge.vehicle(PREFIX).channels()}
    bridge.close()
    refs = [s for s in _strings(json.loads(LAYOUT_FILE.read_text())) if s.startswith("/")]
    assert len(refs) > 20
    fields_seen = 0
    for ref in refs:
        topic, _, path = ref.partition(".")
        assert topic in channels, f"{ref}: no such topic"
        if not path:
            continue
        schema = channels[topic].schema()
        assert schema.encoding == "jsonschema", ref  # the plots read the JSON channels
        field = re.match(r"[a-z0-9_]+", path).group(0)
        assert field in json.loads(schema.data)["properties"], f"{ref}: no field {field}"
        fields_seen += 1
    assert fields_seen > 20


def test_several_vehicles_get_series_each(tmp_path) -> None:
    text = layout_json(["sinsd/a", "sinsd/b"])
    for p in ("a", "b"):
        assert f"/sinsd/{p}/fix" in text and f"/sinsd/{p}/nav.position_sigma_m[0]" in text
    out = tmp_path / "two.json"
    assert main(["--prefix", "sinsd/a", "--prefix", "sinsd/b", str(out)]) == 0
    assert out.read_text() == text
