"""Paper method: motion graphs H/P/B in degrees, in the track's Euler order, continuous over +-180 and gimbal."""

from __future__ import annotations

import numpy as np
import pytest

from kfusd import quat
from kfusd.io.bvh import read_bvh
from kfusd.model import Kind, Track
from kfusd.paper.motion_graph import axis_labels, default_order, graph_order, motion_graph, track_motion_graph


def test_graphs_are_the_euler_angles_of_the_order_and_unwrap_past_180():
    n = 90
    s = np.linspace(0.0, 1.0, n)
    angles = np.stack([-170.0 + 700.0 * s, 30.0 * np.sin(6 * s), 120.0 * np.cos(4 * s)], axis=1)  # degrees
    for order in ("ZYX", "ZXY", "YXZ"):
        q = quat.from_euler(np.radians(angles), order)
        q[::3] *= -1.0  # sign flips must not matter
        graph = motion_graph(q, order)
        assert np.abs(graph - angles).max() < 1e-8, order
    assert np.ptp(graph[:, 0]) == pytest.approx(700.0)  # heading went twice around, without jumps


def test_gimbal_pass_stays_continuous():
    pitch = np.linspace(60.0, 120.0, 40)  # crosses 90 degrees between samples
    angles = np.stack([np.linspace(10, 50, 40), pitch, np.linspace(-20, 30, 40)], axis=1)
    q = quat.from_euler(np.radians(angles), "YXZ")
    graph = motion_graph(q, "YXZ")
    assert np.abs(np.diff(graph, axis=0)).max() < 10.0
    back = quat.from_euler(np.radians(graph), "YXZ")
    assert np.degrees(quat.angle(back, q)).max() < 1e-6


def test_orders_and_labels():
    assert default_order("Y") == "YXZ" and default_order("Z") == "ZXY"
    assert axis_labels("ZYX") == {"H": "Z", "P": "Y", "B": "X"}
    q = np.tile([0.0, 0.0, 0.0, 1.0], (3, 1))
    bvh = Track("a", 0, Kind.ROTATION, [0, 1, 2], q, euler_order="ZXY")
    plain = Track("b", 0, Kind.ROTATION, [0, 1, 2], q)
    assert graph_order(bvh) == "ZXY" and graph_order(bvh, "Z") == "ZXY"
    assert graph_order(plain) == "YXZ" and graph_order(plain, "Z") == "ZXY"
    with pytest.raises(ValueError):
        graph_order(Track("c", 0, Kind.TRANSLATION, [0, 1, 2], np.zeros((3, 3))))


def test_bvh_graphs_are_the_files_own_channel_curves(tmp_path):
    frames = np.array(
        [
            [0, 0, 0, 10, 20, 30, 5, -40, 60],
            [0, 0, 0, 12, 25, 35, 10, -45, 120],
            [0, 0, 0, 14, 30, 40, 15, -50, 178],
            [0, 0, 0, 16, 35, 45, 20, -55, -178],  # the file wraps from +178 to -178
            [0, 0, 0, 18, 40, 50, 25, -60, -120],
        ],
        dtype=float,
    )
    text = (
        "HIERARCHY\nROOT Hips\n{\n OFFSET 0 0 0\n CHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation "
        "Xrotation\n JOINT Arm\n {\n  OFFSET 0 5 0\n  CHANNELS 3 Yrotation Xrotation Zrotation\n  End Site\n  {\n"
        "   OFFSET 0 2 0\n  }\n }\n}\nMOTION\nFrames: 5\nFrame Time: 0.0333333\n"
        + "\n".join(" ".join(f"{v:g}" for v in row) for row in frames)
        + "\n"
    )
    path = tmp_path / "two.bvh"
    path.write_text(text)
    clip = read_bvh(path).clips[0]
    rot = {t.joint: t for t in clip.tracks if t.kind == Kind.ROTATION}
    hips, order_h = track_motion_graph(rot[0])
    arm, order_a = track_motion_graph(rot[1])
    assert (order_h, order_a) == ("ZYX", "YXZ")
    assert np.allclose(hips, frames[:, 3:6], atol=1e-6)
    expected_arm = frames[:, 6:9].copy()
    expected_arm[3:, 2] += 360.0  # unwrapped: 178 -> 182 -> 240
    assert np.allclose(arm, expected_arm, atol=1e-6)
