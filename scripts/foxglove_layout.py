#!/usr/bin/env python3
"""Writes docs/foxglove_layout.json: the Foxglove layout for the live graph (the foxglove_bridge node)
and its recordings, built with the Foxglove SDK's layout classes (foxglove.layouts).

    python scripts/foxglove_layout.py            # (re)writes docs/foxglove_layout.json
    python scripts/foxglove_layout.py --check    # exit 1 if the committed file differs

Left: the 3D scene (the arm from /robot_description moved by /frames, the tool /scene/tool, the
terrain /scene/terrain, the particles /regolith/points); right: both depth images above a plot of the
joint positions and the tool wrench, and the excavation metrics and reward terms. In Foxglove:
Layouts > Import from file.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import foxglove.layouts as L

OUT = Path(__file__).resolve().parents[1] / "docs" / "foxglove_layout.json"
JOINTS = 7
CAMERAS = ("front", "side")


def three_d() -> L.ThreeDeePanel:
    urdf = L.BaseRendererUrdfLayerSettings(
        layer_id="foxglove.Urdf", source_type="topic", topic="/robot_description", label="Panda",
        control_mode="transforms", order=1, instance_id="urdf-panda", visible=True)
    grid = L.BaseRendererGridLayerSettings(layer_id="foxglove.Grid", frame_id="world", size=2.0, divisions=20,
                                           instance_id="grid", order=2, visible=True)
    topics = {
        "/scene/tool": L.BaseRendererSceneUpdateTopicSettings(visible=True),
        "/scene/terrain": L.BaseRendererSceneUpdateTopicSettings(visible=True),
        "/regolith/points": L.BaseRendererPointCloudTopicSettings(
            visible=True, point_size=3.0, point_shape="circle", cube_outline=False, color_mode="colormap",
            color_field="z", color_map="turbo", decay_time=0.0),
    }
    config = L.ThreeDeeConfig(
        follow_tf="world", layers={"urdf-panda": urdf, "grid": grid}, topics=topics,
        camera_state=L.ThreeDeeCameraState(distance=1.6, perspective=True, phi=60.0, theta_offset=135.0,
                                           target=(0.45, 0.0, 0.0), fovy=45.0, near=0.01, far=100.0),
        scene=L.BaseRendererSceneSettings(mesh_up_axis="z_up", ignore_collada_up_axis=False))
    return L.ThreeDeePanel(config=config, title="Scoop, pile and arm")


def depth(camera: str) -> L.ImagePanel:
    mode = L.ImageModeConfig(image_topic=f"/camera_{camera}/depth/image_raw", color_mode="colormap",
                             color_map="turbo", calibration_topic=f"/camera_{camera}/depth/camera_info")
    return L.ImagePanel(config=L.ImageConfig(image_mode=mode), title=f"Depth, {camera} camera")


def plot() -> L.PlotPanel:
    series = [L.PlotSeries(value=f"/joint_states.position[{i}]", label=f"q{i + 1}", enabled=True)
              for i in range(JOINTS)]
    series += [L.PlotSeries(value=f"/tool/wrench.wrench.force.{a}", label=f"F{a}", enabled=False) for a in "xyz"]
    return L.PlotPanel(config=L.PlotConfig(paths=series, show_legend=True, legend_display="top",
                                           x_axis_val="timestamp"), title="Joint positions (rad), tool force (N)")


def raw(topic: str, title: str) -> L.RawMessagesPanel:
    return L.RawMessagesPanel(config=L.RawMessagesConfig(topic_path=topic, expansion="all"), title=title)


def layout() -> L.Layout:
    images = L.SplitContainer(direction="row", items=[L.SplitItem(proportion=1.0, content=depth(c))
                                                       for c in CAMERAS])
    numbers = L.SplitContainer(direction="row", items=[
        L.SplitItem(proportion=1.0, content=raw("/regolith/metrics", "Excavation metrics")),
        L.SplitItem(proportion=1.0, content=raw("/reward_terms", "Reward terms"))])
    right = L.SplitContainer(direction="column", items=[
        L.SplitItem(proportion=1.0, content=images), L.SplitItem(proportion=1.0, content=plot()),
        L.SplitItem(proportion=1.0, content=numbers)])
    return L.Layout(content=L.SplitContainer(direction="row", items=[
        L.SplitItem(proportion=1.2, content=three_d()), L.SplitItem(proportion=1.0, content=right)]))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="exit 1 if the committed file differs")
    args = parser.parse_args(argv)
    text = layout().to_json() + "\n"
    if args.check:
        same = OUT.is_file() and OUT.read_text() == text
        print(f"{OUT}: {'up to date' if same else 'differs from scripts/foxglove_layout.py: run it'}")
        return 0 if same else 1
    OUT.write_text(text)
    print(f"wrote {OUT}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
