"""USD adapter: UsdSkel ``SkelAnimation`` samples in and out of the neutral model.

Reading (:meth:`UsdDocument.open`, :meth:`UsdDocument.from_stage`)
    The stage is opened with every payload loaded and read **composed**: sublayers, references, payloads, selected
    variants, reference/sublayer time offsets and scales and value clips all apply. Every ``SkelAnimation`` prim
    becomes one :class:`~kfusd.model.Clip` named by its prim path. Each time-sampled attribute (``rotations``
    quatf[], ``translations`` float3[], ``scales`` half3[], ``blendShapeWeights`` float[]) gives one Track per
    joint (``"<prim>.<attr>:<joint token>"``, group ``"<prim>.<attr>"``, since one USD sample holds every joint),
    or one Track for all blend-shape weights (joint -1). Attributes with only a default value give no track.
    Times are time codes / ``timeCodesPerSecond``. ``Clip.skeleton`` is the Skeleton that binds the animation
    (``skel:animationSource``, inherited): its joint order, topology parents and ``restTransforms`` (decomposed
    into T, R, S); ``Track.joint`` indexes it. An unbound animation gets a hierarchy from its own joint paths with
    identity rest (noted). Array lengths that disagree with ``joints``/``blendShapes``, NaN/Inf and zero-length
    quaternions are refused with :class:`~kfusd.errors.InputError`; quaternion signs are kept as read. The
    composed ``customData["kfusd"]`` of the SkelAnimation (what an earlier kfusd run spent,
    :func:`kfusd.model.checked_prior`) becomes ``Clip.prior``; a malformed one is ignored with a note.

Writing (:meth:`UsdDocument.save`)
    Only animation time samples change; every other prim, attribute, composition arc and layer metadatum
    (timeCodesPerSecond, framesPerSecond, start/endTimeCode, metersPerUnit, upAxis, defaultPrim, customLayerData)
    is copied as it is (``Sdf.Layer.TransferContent``). Where each attribute's composed samples come from decides
    what is written; every case other than the first is reported in :attr:`UsdDocument.write_notes` (and appended
    to ``animations.notes``):

    1. **Root layer** (the usual single-file asset): the output is a copy of the root layer with those samples
       replaced, mapped back through any internal-reference offset.
    2. **Another loose layer** (a referenced or payloaded animation file, a sublayer): that layer is copied beside
       the output as ``<name>.kf<suffix>`` with its samples replaced, written in that layer's own time codes (the
       composed times mapped back through the arc's offset/scale and the layer's timeCodesPerSecond). Every layer
       between it and the root is copied the same way (``<name>.kf<suffix>``) and the arcs in the copies point to
       the copies, keeping their layer offsets. A ``.kf`` copy of that name already in the output folder is
       replaced (kfusd never overwrites an input layer; it picks ``.kf2``... instead).
    3. **A member layer of the input .usdz**: replaced inside the new package.
    4. **Value clips, the session layer, an in-memory layer, another package, a loose layer outside an input
       .usdz, or a source spec that several animations share** (an inherited class, one file referenced twice):
       the source is left alone and the thinned samples are written as an *override* (time samples on the
       attribute at its stage path) in the output's root layer, which is stronger; the composed result is the
       thinned curve, but the file holding the dense samples is still used, so nothing gets smaller.

    Relative asset paths in every copy are re-anchored when it is written to another folder. A ``.usdz`` input
    is re-packaged: the root layer (its first entry) is exported in its own format and every other entry is copied
    byte for byte with its original name, order and timestamp, 64-byte aligned, uncompressed. Same input + clips
    give byte-identical files (usda, usdc and usdz). All files are written to temporary files first and each is
    then renamed into place.

    Provenance: the prim spec of every SkelAnimation attribute whose samples are written (in whichever layer gets
    them: root, ``.kf`` copy, package member, override) gets the clip's ``prior`` as ``customData["kfusd"]``
    (None values left out, other customData kept; a None prior removes one read from the file).

    Tracks absent from a clip, and joints the Skeleton does not know, keep their original curve: at the clip's
    key times of that attribute they take the original composed value. A clip without any track of an
    attribute leaves that attribute untouched, and so does a clip whose tracks hold exactly the samples read.
    Every written attribute keeps at least one sample. An output path equal to the input's root file is an
    in-place write (atomic; the caller decides); any other layer the stage uses is never overwritten.

Limits
    Layers are rewritten by Sdf, so usda comments and formatting are not kept and a usdc is re-encoded by this
    usd-core (content equal, bytes not). SkelAnimations inside instances (instance proxies) are not read (noted).
    USD's stderr diagnostics are captured by redirecting file descriptor 2 while a stage is opened, read or
    written, so use one process (not one thread) per concurrent document.
"""

from __future__ import annotations

import errno
import os
from pathlib import Path

from pxr import Ar, Tf, Usd

from kfusd.errors import InputError, UsageError
from kfusd.io import usd_write
from kfusd.io.usd_read import (
    Channel,
    captured_stderr,
    open_stage,
    read_stage,
    tf_error_message,
    usd_diagnostic_notes,
)
from kfusd.mesh import MeshSet
from kfusd.model import Animations, Clip
from kfusd.paths import Use, claim, refuse_overlap, same_path

__all__ = ["UsdDocument"]


class UsdDocument:
    """An opened USD stage, its animations in the neutral model, and the means to write thinned copies."""

    path: Path
    animations: Animations
    write_notes: list[str]
    """Notes of the last :meth:`save` (where the samples went, overrides written)."""

    def __init__(self, stage: Usd.Stage, path: Path, notes: list[str] | None = None) -> None:
        self._stage = stage
        self.path = path
        with captured_stderr() as lines:
            try:
                result = read_stage(stage, path)
            except Tf.ErrorException as exc:
                raise InputError(path, f"USD failed while reading: {tf_error_message(exc)[0]}") from None
        self.animations = result.animations
        self.animations.notes[:0] = list(notes or []) + usd_diagnostic_notes(lines)
        self._channels: dict[str, Channel] = result.channels
        self._groups: dict[str, list[str]] = {c.name: [] for c in self.animations.clips}
        for group, ch in self._channels.items():
            self._groups[str(ch.attr.GetPrim().GetPath())].append(group)
        self.write_notes = []
        self.protect: list[Use] = []
        """Paths the rest of the run reads or writes: :meth:`save` refuses to write a layer copy over one."""
        self.run: str | None = None
        """The batch run's id: :meth:`save` claims each layer copy for this document in that run (another input
        of the run that needs the same copy is refused, see :func:`kfusd.paths.claim`)."""

    def read_files(self) -> list[Path]:
        """Every file the stage uses (its layers; a package once)."""
        files = [self.path]
        for lyr in self._stage.GetUsedLayers():
            f = lyr.realPath
            if Ar.IsPackageRelativePath(lyr.identifier):
                f = Ar.SplitPackageRelativePathOuter(lyr.identifier)[0]
            if not lyr.anonymous and f and not any(same_path(f, g) for g in files):
                files.append(Path(f))
        return files

    @classmethod
    def open(cls, path: str | Path, *, allow_outside: bool | None = None) -> UsdDocument:
        """Open a .usda/.usdc/.usd/.usdz file (all payloads loaded); InputError on bad input. ``allow_outside``:
        let it use layers outside its folder tree (default None: ``KFUSD_ALLOW_OUTSIDE=1``, else refused)."""
        path = Path(path)
        stage, notes = open_stage(path, allow_outside=allow_outside)
        return cls(stage, path, notes)

    @classmethod
    def from_stage(cls, stage: Usd.Stage) -> UsdDocument:
        """Wrap an already open stage (its in-memory state is what gets read and written)."""
        root = stage.GetRootLayer()
        path = Path(root.realPath) if root.realPath else Path(root.identifier)
        return cls(stage, path)

    @property
    def stage(self) -> Usd.Stage:
        return self._stage

    def mesh_sets(self) -> dict[str, MeshSet]:
        """Per clip name (SkelAnimation prim path): the meshes its Skeleton deforms through UsdSkel
        (:func:`kfusd.io.usd_mesh.read_stage_meshes`), what the mesh-aware bound covers."""
        from kfusd.io.usd_mesh import read_stage_meshes

        return read_stage_meshes(self._stage)[0]

    @property
    def is_package(self) -> bool:
        return self._stage.GetRootLayer().GetFileFormat().formatId == "usdz"

    def default_output(self) -> Path:
        """``shot.kf.usda`` beside ``shot.usda`` (same suffix: ``x.kf.usdc``, ``x.kf.usdz``)."""
        root = self._stage.GetRootLayer()
        if root.anonymous or not root.realPath:
            raise UsageError(None, "the stage is in memory only: give an output path")
        p = Path(root.realPath)
        return p.with_name(f"{p.stem}.kf{p.suffix}")

    def save(self, clips: list[Clip], dest: str | Path) -> list[Path]:
        """Write the thinned document to ``dest``; returns every file written (``dest`` first, then any thinned
        copies of other layers). ``clips`` are matched to this document's by ``Clip.name`` and ``Track.id``."""
        dest = Path(dest)
        usd_write.check_dest(self._stage, dest, self.is_package)
        tcps = float(self._stage.GetTimeCodesPerSecond())
        with captured_stderr() as lines:
            samples = usd_write.samples_for_clips(self._channels, self._groups, clips, tcps)
            the_plan = usd_write.plan(self._stage, samples, dest, self.is_package, self._channels)
            protect = [*self.protect, *(Use(f, f"a layer {self.path} uses", self.path) for f in self.read_files())]
            for copy in the_plan.copies.values():
                refuse_overlap(copy, f"the thinned layer copy for {self.path}", protect)
                if self.run is not None:
                    claim(copy, self.run, self.path)
            try:
                written = usd_write.write(self._stage, the_plan, dest, self.is_package)
            except Tf.ErrorException as exc:
                raise _write_error(dest, exc) from None
        self.write_notes = the_plan.notes + usd_diagnostic_notes(lines)
        self.animations.notes.extend(self.write_notes)
        return written


_WRITE_ERRNO = {
    "file too large": errno.EFBIG,
    "no space left": errno.ENOSPC,
    "read-only file system": errno.EROFS,
    "permission denied": errno.EACCES,
    "disk quota": errno.EDQUOT,
}
"""The system's words in USD's write errors, and the errno they stand for."""


def _write_error(dest: Path, exc: BaseException) -> Exception:
    """One short error for a USD write that failed: an OSError (the CLI's exit 2, "the machine said no") when
    USD's first message is the system's (file too large, disk full, read-only, permission), else an InputError
    with that first message only (USD repeats its error for every buffer it could not flush: 600 kB of text)."""
    message, _line = tf_error_message(exc)
    lowered = message.lower()
    for words, code in _WRITE_ERRNO.items():
        if words in lowered:
            return OSError(code, os.strerror(code), str(dest))
    return InputError(dest, f"USD failed while writing: {message}")


def open_usd(path: str | Path, *, allow_outside: bool | None = None) -> UsdDocument:
    """Shorthand for :meth:`UsdDocument.open`."""
    return UsdDocument.open(path, allow_outside=allow_outside)
