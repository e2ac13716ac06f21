"""kfusd: keyframe reduction for USD, glTF and BVH animation, with error bounds in real units.

Python API (see :mod:`kfusd.api`)::

    import kfusd
    report = kfusd.compress_asset("shot.usda", max_error="1mm")

``kfusd.compress`` is the module :mod:`kfusd.compress` (open, reduce, write), never a function: the API function
is :func:`compress_asset` (like :func:`check_asset`).

The API names are loaded from :mod:`kfusd.api` on first use (PEP 562), not by ``import kfusd``: importing any
``kfusd.<module>`` runs this file first, and the API imports every reader, writer and converter, which a run of
one format does not need (``python -X importtime -m kfusd compress shot.usdc ...``).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

__version__ = "0.1.0"

from kfusd.errors import CheckFailed, InputError, KfusdError, UsageError  # noqa: E402

if TYPE_CHECKING:
    from kfusd.api import Report, check_asset, compress_gltf, compress_stage, make_options
    from kfusd.api import compress as compress_asset

_API = {
    "Report": "Report",
    "check_asset": "check_asset",
    "compress_asset": "compress",
    "compress_gltf": "compress_gltf",
    "compress_stage": "compress_stage",
    "make_options": "make_options",
}
"""Public name -> its name in :mod:`kfusd.api`."""


def __getattr__(name: str) -> Any:
    """The API names of :data:`_API`, imported from :mod:`kfusd.api` when first asked for."""
    if name in _API:
        from kfusd import api

        value = getattr(api, _API[name])
        globals()[name] = value
        return value
    raise AttributeError(f"module 'kfusd' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_API))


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
