"""kfusd: keyframe reduction for USD, glTF and BVH animation, with error bounds in real units.

Python API (see :mod:`kfusd.api`)::

    import kfusd
    report = kfusd.compress("shot.usda", max_error="1mm")
"""

__version__ = "0.1.0"

from kfusd.api import Report, check_asset, compress, compress_gltf, compress_stage, make_options  # noqa: E402
from kfusd.errors import CheckFailed, InputError, KfusdError, UsageError  # noqa: E402

__all__ = [
    "CheckFailed",
    "InputError",
    "KfusdError",
    "Report",
    "UsageError",
    "__version__",
    "check_asset",
    "compress",
    "compress_gltf",
    "compress_stage",
    "make_options",
]
