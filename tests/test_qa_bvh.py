"""QA: BVH unit guessing on a Z-up skeleton (docs/qa.md, D4).

BVH does not say which axis is up. Most files are Y-up, but Z-up exports exist (pybvh's bvh_example.bvh, MIT, a
Z-up humanoid about 63 units tall, is one; checked by hand, not committed). kfusd guesses the unit from the rest
pose's Y extent only, so a Z-up human in centimetres, 170 units tall and 25 units deep, is read as a CMU-unit
figure 9.6 m tall, and its 1 mm default bound is applied to that giant (it keeps nearly every key). Fixed on
branch qa (kfusd.io.bvh.rest_height: an axis whose extent is over twice the Y extent is taken as up).
"""

from __future__ import annotations

from pathlib import Path

from kfusd.io.bvh import read_bvh
from kfusd.size import skeleton_size_m

Z_UP_CM = """HIERARCHY
ROOT Hips
{
  OFFSET 0 0 95
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT Spine
  {
    OFFSET 0 -2 30
    CHANNELS 3 Zrotation Xrotation Yrotation
    JOINT Head
    {
      OFFSET 0 3 45
      CHANNELS 3 Zrotation Xrotation Yrotation
      End Site
      {
        OFFSET 0 0 0
      }
    }
  }
  JOINT LeftLeg
  {
    OFFSET 10 0 -50
    CHANNELS 3 Zrotation Xrotation Yrotation
    JOINT LeftFoot
    {
      OFFSET 0 0 -45
      CHANNELS 3 Zrotation Xrotation Yrotation
      End Site
      {
        OFFSET 0 20 0
      }
    }
  }
}
MOTION
Frames: 3
Frame Time: 0.033333
0 0 95 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0
0 1 95 0 0 0 5 0 0 0 0 0 3 0 0 0 0 0
0 2 95 0 0 0 10 0 0 0 0 0 6 0 0 0 0 0
"""


def test_z_up_centimetre_human_is_read_human_sized(tmp_path: Path) -> None:
    path = tmp_path / "z_up_cm.bvh"
    path.write_text(Z_UP_CM)
    clip = read_bvh(path).clips[0]
    size = skeleton_size_m(clip)
    assert size is not None and 1.0 <= size <= 2.5, f"read {size:.2f} m across (guess {clip.skeleton.meters_per_unit})"
