"""kfusd: keyframe reduction for USD, glTF and BVH animation, with error bounds in real units.

Python API (see :mod:`kfusd.api`)::

    import kfusd
    report = kfusd.compress_asset("shot.usda", max_error="1mm")

``kfusd.compress`` is the module :mod:`kfusd.compress` (open, reduce, write), never a function: the API function
is :func:`compress_asset` (like :func:`check_asset`).
"""

__version__ = "0.1.0"

from kfusd.api import Report, check_asset, compress_gltf, compress_stage, make_options  # noqa: E402
from kfusd.api import compress as compress_asset  # noqa: E402
from kfusd.errors import CheckFailed, InputError, KfusdError, UsageError  # noqa: E402

__all__ = [
    "CheckFailed",
    "InputError",
    "KfusdError",
    "Report",
    "UsageError",
    "__version__",
    "check_asset",
    "compress_asset",
    "compress_gltf",
    "compress_stage",
    "make_options",
]
