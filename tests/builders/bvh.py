"""BVH text built in memory."""

from __future__ import annotations

import textwrap

SMALL = textwrap.dedent(
    """\
    HIERARCHY
    ROOT Hips
    {
    \tOFFSET 0.0 0.0 0.0
    \tCHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
    \tJOINT Spine
    \t{
    \t\tOFFSET 0.0 10.0 0.0
    \t\tCHANNELS 3 Zrotation Yrotation Xrotation
    \t\tJOINT Head
    \t\t{
    \t\t\tOFFSET 1.0 5.0 0.5
    \t\t\tCHANNELS 3 Xrotation Yrotation Zrotation
    \t\t\tEnd Site
    \t\t\t{
    \t\t\t\tOFFSET 0.0 3.0 0.0
    \t\t\t}
    \t\t}
    \t}
    \tJOINT Leg
    \t{
    \t\tOFFSET 2.0 -1.0 0.0
    \t\tCHANNELS 3 Yrotation Zrotation Xrotation
    \t}
    }
    MOTION
    Frames: 3
    Frame Time: 0.0333333
    1 2 3 10 20 30 0 0 0 0 0 0 0 0 0
    0 0 0 0 0 0 45 -30 60 170 -80 10 5 15 -25
    -4 5 -6 -90 89.9 180 -120 33 7 12 -45 90 -179 1 2
    """
)
