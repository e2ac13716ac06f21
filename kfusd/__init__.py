"""kfusd: keyframe reduction for USD, glTF and BVH animation, with error bounds in real units."""

__version__ = "0.1.0"
