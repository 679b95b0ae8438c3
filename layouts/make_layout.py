"""Writes gimbalctl.json, the Foxglove layout for gimbalctl's channels (live --view or an .mcap recording).

Run ``python layouts/make_layout.py`` after changing it (needs foxglove-sdk: ``pip install 'gimbalctl[view]'``);
a test checks the JSON file is what this script makes. Left: the 3-D panel on the payload (the scene,
the frames, a grid on the base). Right: the tracking error, the joints commanded and measured, the joint
speeds and their margins to the limits. Joints are numbered base → payload (0, 1, 2), as in any config.
"""
from __future__ import annotations

import json
from pathlib import Path

STATE = "/gimbal/state"
COLOURS = ("#1f77b4", "#ff7f0e", "#2ca02c")


def layout_json() -> str:
    """The layout as indented JSON text."""
    import foxglove.layouts as fl

    def series(path: str, label: str, colour: str, dashed: bool = False) -> "fl.PlotSeries":
        return fl.PlotSeries(value=f"{STATE}.{path}", label=label, color=colour,
                             line_style="dashed" if dashed else None, timestamp_method="receiveTime")

    def plot(title: str, paths: list, y_label: str) -> "fl.PlotPanel":
        return fl.PlotPanel(title=title, config=fl.PlotConfig(paths=paths, show_legend=True,
                                                              legend_display="top", is_synced=True,
                                                              y_axis_label=y_label))

    three_d = fl.ThreeDeePanel(title="gimbal (payload)", config=fl.ThreeDeeConfig(
        follow_tf="payload", follow_mode="follow-position",
        camera_state=fl.ThreeDeeCameraState(distance=0.7, perspective=True, phi=60.0, theta_offset=35.0,
                                            target_offset=(0.0, 0.0, 0.0)),
        scene=fl.BaseRendererSceneSettings(transforms=fl.BaseRendererTransforms(show_label=True,
                                                                              axis_size=0.06)),
        layers={"grid": fl.BaseRendererGridLayerSettings(frame_id="base", size=1.0, divisions=20)},
        topics={"/gimbal/scene": fl.BaseRendererSceneUpdateTopicSettings(visible=True)}))
    error = plot("tracking error", [series("err_deg", "error (target vs fk(measured))", "#d62728")], "deg")
    joints = plot("joints", [s for i in range(3) for s in (
        series(f"cmd_deg[{i}]", f"joint {i} commanded", COLOURS[i], dashed=True),
        series(f"meas_deg[{i}]", f"joint {i} measured", COLOURS[i]))], "deg")
    speeds = plot("joint speeds", [s for i in range(3) for s in (
        series(f"vel_deg_s[{i}]", f"joint {i} velocity", COLOURS[i]),
        series(f"speed_margin_deg_s[{i}]", f"joint {i} margin to its speed limit", COLOURS[i], dashed=True))],
        "deg/s")
    layout = fl.Layout(content=fl.SplitContainer(direction="row", items=[
        fl.SplitItem(proportion=1.2, content=three_d),
        fl.SplitItem(proportion=1.0, content=fl.SplitContainer(direction="column", items=[
            fl.SplitItem(content=error), fl.SplitItem(content=joints), fl.SplitItem(content=speeds)]))]))
    return json.dumps(json.loads(layout.to_json()), indent=2) + "\n"


if __name__ == "__main__":
    out = Path(__file__).with_name("gimbalctl.json")
    out.write_text(layout_json(), encoding="utf-8")
    print(f"wrote {out}")
