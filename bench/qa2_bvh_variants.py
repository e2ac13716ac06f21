"""QA (session 7): BVH files in the layouts other exporters write, for bench/qa2_bvh_three.mjs (three.js's
BVHLoader as the independent reader).

    python bench/qa2_bvh_variants.py OUT_DIR

Writes mixed.bvh (the root's rotation channels before its position channels; position channels on child joints,
Truebones-style; a different rotation order per joint; 40 frames at 30 fps, centimetres) and mixed_crlf.bvh (the
same with Windows line ends). Made here, CC0.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

HIERARCHY = """HIERARCHY
ROOT Hips
{
  OFFSET 0 90 0
  CHANNELS 6 Yrotation Xrotation Zrotation Xposition Yposition Zposition
  JOINT Spine
  {
    OFFSET 0 10 0
    CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
    JOINT Head
    {
      OFFSET 0 30 5
      CHANNELS 3 Xrotation Zrotation Yrotation
      End Site
      {
        OFFSET 0 15 0
      }
    }
  }
  JOINT LeftUpLeg
  {
    OFFSET 10 -5 0
    CHANNELS 6 Xposition Yposition Zposition Yrotation Xrotation Zrotation
    JOINT LeftLeg
    {
      OFFSET 0 -40 0
      CHANNELS 3 Zrotation Yrotation Xrotation
      End Site
      {
        OFFSET 0 -40 0
      }
    }
  }
}
"""


def motion(frames: int = 40) -> np.ndarray:
    t = np.arange(frames) / 30
    z = 0 * t
    cols = [20 * np.sin(2 * t), 10 * np.cos(3 * t), 5 * np.sin(t), 10 * np.sin(t), 90 + 2 * np.cos(4 * t), 20 * t]
    cols += [0.5 * np.sin(5 * t), 10 + 0.3 * np.cos(3 * t), 0.2 * t]
    cols += [15 * np.sin(2.5 * t), 30 * np.cos(t), 8 * np.sin(4 * t)]
    cols += [25 * np.sin(3 * t), 12 * np.cos(2 * t), 40 * np.sin(t)]
    cols += [10 + 0.4 * np.sin(t), z - 5, 0.3 * np.cos(2 * t)]
    cols += [30 * np.sin(2 * t), 20 * np.sin(3 * t), 10 * np.cos(t)]
    cols += [45 * np.sin(2.2 * t), 5 * np.cos(t), 60 * np.sin(1.5 * t)]
    return np.stack(cols, 1)


def main(argv: list[str]) -> int:
    out = Path(argv[0]) if argv else Path(".")
    out.mkdir(parents=True, exist_ok=True)
    m = motion()
    for name, eol in (("mixed.bvh", "\n"), ("mixed_crlf.bvh", "\r\n")):
        lines = [*HIERARCHY.splitlines(), "MOTION", f"Frames: {len(m)}", "Frame Time: 0.0333333"]
        lines += [" ".join(f"{x:.5f}" for x in row) for row in m]
        (out / name).write_bytes((eol.join(lines) + eol).encode())
        print(out / name)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
