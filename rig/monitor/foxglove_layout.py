"""The Foxglove layout shipped as docs/foxglove-layout.json: the live view's (and the MCAP export's) panels.

Why generated: the panels name topics and message fields, and those are defined once, in
rig.exports.foxglove_messages; building the layout from the same constants (and each panel's config from the
SDK's typed layout classes, whose field names are Foxglove's) keeps the file from drifting, and a test
checks the shipped file against this module. The file is in the form Foxglove's "Import from file" reads
(panel configs by id, and a tree of splits), so it works in the desktop app and the web app alike.

Arrangement: left, the wrist camera above the two tactile sensors' maps (rows left/right finger, columns X, Y,
Z above the pre-contact baseline, colour-mapped); right, the slip decision and p(slip) on top, then the
gripper opening and arm z, the phase over time, and the trial and the view's counters.

Regenerate: `python -m rig.monitor.foxglove_layout > docs/foxglove-layout.json`.
"""
from __future__ import annotations

import json
import sys

import foxglove.layouts as fl

from rig.exports.foxglove_messages import (AXES, SENSOR_SIDES, TOPIC_CAMERA, TOPIC_MONITOR, TOPIC_STATE,
                                           TOPIC_TRIAL, tactile_map_topic)

TOPIC_STATUS = "/live_view/status"      # rig.monitor.foxglove_view.TOPIC_STATUS (kept light: no server import)
TACTILE_RANGE = {"x": (-300.0, 300.0), "y": (-300.0, 300.0), "z": (0.0, 800.0)}   # counts above baseline


def _panel_dict(panel) -> tuple[str, dict]:
    """(panel type, config) of an SDK layout panel, in the app's key names."""
    d = json.loads(panel.to_json())
    config = dict(d.get("config") or {})
    if d.get("title"):
        config["foxglovePanelTitle"] = d["title"]
    return d["panelType"], config


class _Builder:
    def __init__(self):
        self.config_by_id: dict[str, dict] = {}

    def panel(self, slug: str, panel) -> str:
        kind, config = _panel_dict(panel)
        pid = f"{kind}!{slug}"
        self.config_by_id[pid] = config
        return pid

    @staticmethod
    def split(direction: str, items: list[tuple[float, object]]):
        """A row or column of (proportion, node) as the app's binary tree of splits."""
        if len(items) == 1:
            return items[0][1]
        (p0, first), rest = items[0], items[1:]
        total = p0 + sum(p for p, _ in rest)
        return {"first": first, "second": _Builder.split(direction, rest), "direction": direction,
                "splitPercentage": round(100.0 * p0 / total, 2)}


def _plot(title: str, series: list[tuple[str, str]], y_min=None, y_max=None) -> fl.PlotPanel:
    return fl.PlotPanel(title=title, config=fl.PlotConfig(
        paths=[fl.PlotSeries(value=path, label=label, timestamp_method="receiveTime") for path, label in series],
        min_y_value=y_min, max_y_value=y_max, show_legend=True))


def layout() -> dict:
    b = _Builder()
    camera = b.panel("camera", fl.ImagePanel(title="wrist camera", config=fl.ImageConfig(
        image_mode=fl.ImageModeConfig(image_topic=TOPIC_CAMERA))))
    rows = []
    for s, side in enumerate(SENSOR_SIDES):
        cells = []
        for axis in AXES:
            lo, hi = TACTILE_RANGE[axis]
            cells.append((1.0, b.panel(f"tactile-{side}-{axis}", fl.ImagePanel(
                title=f"{side} finger {axis.upper()}", config=fl.ImageConfig(image_mode=fl.ImageModeConfig(
                    image_topic=tactile_map_topic(s, axis), color_mode="colormap", color_map="turbo",
                    min_value=lo, max_value=hi))))))
        rows.append((1.0, b.split("row", cells)))
    left = b.split("column", [(1.6, camera), (1.0, b.split("column", rows))])

    decision = b.panel("slip-decision", fl.IndicatorPanel(title="slip decision", config=fl.IndicatorConfig(
        path=f"{TOPIC_MONITOR}.slip", style="background",
        rules=[fl.IndicatorRule(operator="=", raw_value="true", color="#d62728", label="SLIP")],
        fallback_color="#2ca02c", fallback_label="no slip")))
    p_gauge = b.panel("p-slip-gauge", fl.GaugePanel(title="p(slip)", config=fl.GaugeConfig(
        path=f"{TOPIC_MONITOR}.p_slip", min_value=0.0, max_value=1.0)))
    p_plot = b.panel("p-slip", _plot("p(slip)", [(f"{TOPIC_MONITOR}.p_slip", "p(slip)")], 0.0, 1.0))
    gripper = b.panel("gripper", _plot("gripper opening (mm)", [(f"{TOPIC_STATE}.gripper_mm", "gripper mm")]))
    z = b.panel("z", _plot("arm z (mm)", [(f"{TOPIC_STATE}.z_mm", "z mm")]))
    phase = b.panel("phase", fl.StateTransitionsPanel(title="phase", config=fl.StateTransitionsConfig(
        paths=[fl.StateTransitionsSeries(value=f"{TOPIC_STATE}.phase", label="phase",
                                         timestamp_method="receiveTime")])))
    trial = b.panel("trial", fl.RawMessagesPanel(title="trial", config=fl.RawMessagesConfig(topic_path=TOPIC_TRIAL)))
    status = b.panel("view-status", fl.RawMessagesPanel(title="live view", config=fl.RawMessagesConfig(
        topic_path=TOPIC_STATUS)))
    right = b.split("column", [(0.7, b.split("row", [(1.0, decision), (1.0, p_gauge)])), (1.0, p_plot),
                               (1.0, gripper), (1.0, z), (0.6, phase),
                               (0.9, b.split("row", [(1.0, trial), (1.0, status)]))])
    return {"configById": b.config_by_id, "globalVariables": {}, "userNodes": {},
            "playbackConfig": {"speed": 1.0}, "layout": b.split("row", [(1.2, left), (1.0, right)])}


def layout_json() -> str:
    return json.dumps(layout(), indent=2) + "\n"


if __name__ == "__main__":
    sys.stdout.write(layout_json())
