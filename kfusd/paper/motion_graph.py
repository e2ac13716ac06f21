"""Step 0 of the paper method: the motion graphs, one joint's rotation drawn as three angle curves.

Matsuda & Kondo draw each joint as three curves of angle against frame, "Heading / Pitch / Bank ... the angles
of the x-, y-, and z-axis" (LightWave's names). Here a rotation curve (unit quaternions) becomes three
continuous Euler-angle curves in **degrees**, in an intrinsic axis order:

- ``order`` "ZYX" means R = Rz(a0) @ Ry(a1) @ Rx(a2) (the BVH convention of :func:`kfusd.quat.from_euler`).
- **H, P, B are the first, second and third angle of the order** (outermost to innermost rotation). For
  LightWave's own order "YXZ" (heading about the up axis Y, then pitch about X', then bank about Z'') this is
  exactly LightWave's Heading/Pitch/Bank; for a BVH joint with channels ``Zrotation Yrotation Xrotation`` the
  graphs are the file's own channel curves Z, Y, X, in that order, and H/P/B name them.
- A track with ``euler_order`` (BVH) is drawn in that order. Any other rotation track uses
  :func:`default_order`: heading about the skeleton's up axis, "YXZ" for Y-up (glTF, USD upAxis Y) and "ZXY"
  for Z-up (heading about Z, pitch about X', bank about Y'').

Continuity: :func:`kfusd.quat.to_euler` (which ignores quaternion signs) picks at each frame the
equivalent angle triple nearest the previous frame, so the curves neither jump at +-180 degrees nor switch
branch near gimbal lock (notes section 10). A curve therefore may leave (-180, 180]; the first frame is on the
principal branch (middle angle in [-90, 90]). Left alone: at a frame exactly at gimbal lock (middle angle
+-90 degrees) scipy sets the third angle to zero and the first one absorbs the difference.

On the corpus (5 CMU clips, first frame dropped) the graphs equal the files' own channel curves, up to
multiples of 360 degrees, for 162 of 167 joints. The other five pass near gimbal lock, where the file itself
switches to the other angle triple (one-frame jumps of 103-359 degrees in the file); the graphs stay on one
branch there. Near gimbal lock both the file's and these curves move fast (up to 180 degrees per frame), which
no Euler-curve method handles gracefully; the paper's method inherits this (see bench/paper_experiment.py).
In a clip that starts with a T-pose frame (CMU subject 01) the large first step can put a joint's curves on
the other angle triple for the rest of the clip (still continuous, the same rotations).
"""

from __future__ import annotations

import numpy as np

from kfusd import quat
from kfusd.model import Kind, Track

DEFAULT_ORDERS = {"Y": "YXZ", "Z": "ZXY"}
"""Default graph order by up axis: heading about the up axis first."""


def default_order(up_axis: str = "Y") -> str:
    """The graph order for rotations without a source Euler order: "YXZ" for Y-up, "ZXY" for Z-up."""
    try:
        return DEFAULT_ORDERS[up_axis.upper()]
    except KeyError:
        raise ValueError(f"up axis must be 'Y' or 'Z', got {up_axis!r}") from None


def graph_order(track: Track, up_axis: str = "Y") -> str:
    """The order in which ``track``'s motion graphs are drawn: its ``euler_order`` if set, else the default."""
    if track.kind != Kind.ROTATION:
        raise ValueError(f"track {track.id}: motion graphs are drawn for rotations, not {track.kind.value}")
    return (track.euler_order or default_order(up_axis)).upper()


def axis_labels(order: str) -> dict[str, str]:
    """Which rotation axis each graph is about: ``axis_labels("ZYX") == {"H": "Z", "P": "Y", "B": "X"}``."""
    order = order.upper()
    return {"H": order[0], "P": order[1], "B": order[2]}


def motion_graph(rotations: np.ndarray, order: str) -> np.ndarray:
    """The H/P/B motion graphs (N, 3), degrees, continuous, of a rotation curve (N, 4) xyzw in ``order``.

    Column 0 is H (about ``order[0]``), 1 is P (about ``order[1]``), 2 is B (about ``order[2]``);
    ``kfusd.quat.from_euler(np.radians(graph), order)`` gives the rotations back (up to sign).
    """
    q = np.asarray(rotations, dtype=np.float64).reshape(-1, 4)
    if len(q) == 0:
        return np.zeros((0, 3))
    q = quat.normalize(q)  # the sign of q does not matter: to_euler reads the rotation
    return np.degrees(quat.to_euler(q, order))


def track_motion_graph(track: Track, up_axis: str = "Y") -> tuple[np.ndarray, str]:
    """A rotation track's motion graphs (N, 3) in degrees and the order they were drawn in."""
    order = graph_order(track, up_axis)
    return motion_graph(track.values, order), order
