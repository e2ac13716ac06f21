"""Format adapters. Each reads a file into the neutral model and writes a patched copy of that file.

``open_document(path)`` picks the adapter by extension:

=================  ======================================  =====================================
extension          adapter                                 writes
=================  ======================================  =====================================
.usd .usda .usdc   :class:`kfusd.io.usd.UsdDocument`        a thinned copy, same format
.usdz              :class:`kfusd.io.usd.UsdDocument`        a repackaged thinned usdz
.glb .gltf         :class:`kfusd.io.gltf.GltfDocument`      a thinned copy, same container
.bvh               :class:`kfusd.io.bvh.BvhDocument`        nothing itself: convert to USD or glTF
=================  ======================================  =====================================
"""

from __future__ import annotations

import os
import stat
from pathlib import Path
from typing import Protocol

from kfusd import limits
from kfusd.errors import InputError
from kfusd.model import Animations, Clip

USD_SUFFIXES = (".usd", ".usda", ".usdc", ".usdz")
GLTF_SUFFIXES = (".glb", ".gltf")
BVH_SUFFIXES = (".bvh",)
SUPPORTED_SUFFIXES = USD_SUFFIXES + GLTF_SUFFIXES + BVH_SUFFIXES


class Document(Protocol):
    """An opened animation file: its clips, and a way to write a copy with other keys."""

    path: Path
    animations: Animations

    def save(self, clips: list[Clip], dest: Path) -> object:
        """Write a copy of the document whose animation keys are those of ``clips`` (matched by clip name and
        track id); everything else stays as it was. Atomic; deterministic."""
        ...

    def default_output(self) -> Path | None:
        """Where ``kfusd compress`` writes when no ``-o`` is given (beside the input); None: nowhere."""
        ...


def format_of(path: str | Path) -> str:
    """ "usd", "gltf" or "bvh" from the extension; InputError for anything else."""
    suffix = Path(path).suffix.lower()
    if suffix in USD_SUFFIXES:
        return "usd"
    if suffix in GLTF_SUFFIXES:
        return "gltf"
    if suffix in BVH_SUFFIXES:
        return "bvh"
    raise InputError(path, f"unsupported file type {suffix or '(none)'!r}: kfusd reads {', '.join(SUPPORTED_SUFFIXES)}")


def open_document(
    path: str | Path,
    *,
    bvh_units: float | str = "auto",
    allow_outside: bool | None = None,
    plan_reduction: bool = True,
) -> Document:
    """Open an animation file with the adapter for its extension. Raises InputError on anything unreadable.

    ``plan_reduction`` (default): also InputError when reducing its clips would need more memory than kfusd
    has (:func:`kfusd.limits.check_reduction_memory`, before anything is reduced); ``inspect`` needs not.

    ``allow_outside``: let a USD input use layers outside its folder tree (default None: the environment
    variable ``KFUSD_ALLOW_OUTSIDE=1``, else refused); glTF buffers are always confined."""
    path = Path(path)
    fmt = format_of(path)
    try:
        st = os.stat(path)
    except FileNotFoundError:
        raise InputError(path, "no such file") from None
    except OSError as e:  # a symlink loop, a name too long
        raise InputError(path, f"cannot open: {e.strerror or e}") from None
    if stat.S_ISDIR(st.st_mode):
        raise InputError(path, "is a directory, not a file")
    limits.check_regular(path, st)  # a FIFO or a device would block or never end
    doc: Document
    if fmt == "usd":
        from kfusd.io.usd import UsdDocument

        doc = UsdDocument.open(path, allow_outside=allow_outside)
    elif fmt == "gltf":
        from kfusd.io.gltf import GltfDocument

        doc = GltfDocument.open(path)
    else:
        from kfusd.io.bvh import BvhDocument

        doc = BvhDocument.open(path, units=bvh_units)
    if plan_reduction:
        limits.check_reduction_memory(path, doc.animations.clips)
    return doc
