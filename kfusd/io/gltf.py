"""glTF 2.0 adapter: read every animation of a .glb / .gltf as clips, write thinned clips back into a copy.

Reading (:meth:`GltfDocument.open`): one :class:`~kfusd.model.Clip` per glTF animation, over the whole node
forest (every node is a joint, reordered so parents precede children; rest TRS from the node, matrices
decomposed). Track ids are ``anim<a>/ch<c>`` (animation and channel index), groups ``anim<a>/s<s>`` (one per
sampler). Values are dequantized (normalized integers per the spec); rotation keys off unit length by more than
the reader's tolerance are normalized, the others kept as stored (so that storing them again gives the stored
components: the metric measures the integers the writer keeps);
CUBICSPLINE tangents are per second as glTF stores them. Channels kfusd does not reduce (KHR_animation_pointer,
no target node) are left untouched and listed in ``Animations.notes``.

Provenance: an animation's ``extras.kfusd`` (what an earlier kfusd run spent, :func:`kfusd.model.checked_prior`)
becomes ``Clip.prior``; a malformed one is ignored with a note.

Writing (:meth:`GltfDocument.save`): see :mod:`kfusd.io.gltf_write`. Output is deterministic and atomic; an
animation whose keys changed records its clip's ``prior`` in ``extras.kfusd`` (other extras kept).
"""

from __future__ import annotations

import base64
import contextlib
import glob
import hashlib
import os
import re
import urllib.parse
from pathlib import Path

import numpy as np

from kfusd.errors import InputError, UsageError
from kfusd.io.atomic import write_bytes_atomic
from kfusd.io.gltf_accessors import AccessorError, check_document, is_meshopt_fallback
from kfusd.io.gltf_mesh import read_meshes
from kfusd.io.gltf_read import (
    ChannelSource,
    Container,
    container_from_json,
    load_container,
    node_forest,
    read_animations,
)
from kfusd.io.gltf_write import patch_document, to_glb, to_json
from kfusd.io.web_plan import WebPlan, WebStorage, plan_web
from kfusd.mesh import MeshSet
from kfusd.model import Animations, Clip
from kfusd.paths import gltf_external_files
from kfusd.points import PointSet


class GltfDocument:
    """A loaded glTF 2.0 file: its animations as clips, and enough of the original to write a patched copy."""

    path: Path
    animations: Animations
    joint_nodes: list[int]
    """glTF node index of each joint of the clips' skeleton (joint order puts parents before children)."""
    save_notes: list[str]
    """Notes from the last :meth:`save` (e.g. relative image URIs that the new location breaks)."""

    def __init__(self, container: Container, animations: Animations, sources: dict[tuple[str, str], ChannelSource]):
        self.path = container.path
        self.animations = animations
        self.joint_nodes = node_forest(container.path, container.doc)[0]
        self.save_notes = []
        self._container = container
        self._sources = sources

    @classmethod
    def open(cls, path: str | os.PathLike[str]) -> GltfDocument:
        """Load ``path`` (.glb, or .gltf with .bin files or data URIs). Raises InputError on any bad input."""
        return cls._from_container(load_container(Path(path)))

    @classmethod
    def from_pygltflib(cls, gltf: object) -> GltfDocument:
        """Wrap a loaded ``pygltflib.GLTF2``: its in-memory state is read (serialized with its ``to_json``, which
        writes glTF defaults such as ``normalized: false`` explicitly and its own ``asset.generator`` where the
        file had none); external buffers resolve beside the file it was loaded from. The object is not changed.
        """
        folder = Path(getattr(gltf, "_path", None) or ".")
        name = getattr(gltf, "_name", None) or "memory.glb"
        blob = gltf.binary_blob()  # type: ignore[attr-defined]
        path = folder / name
        try:
            text = gltf.to_json().encode("utf-8")  # type: ignore[attr-defined]
        except (TypeError, ValueError) as e:
            raise InputError(path, f"pygltflib cannot serialize this GLTF2 object: {e}") from None
        binary = blob is not None or path.suffix.lower() == ".glb"
        container = container_from_json(path, text, bytes(blob) if blob is not None else None, binary)
        return cls._from_container(container)

    @classmethod
    def _from_container(cls, container: Container) -> GltfDocument:
        try:
            check_document(container.doc, container.buffers)
        except AccessorError as e:
            raise InputError(container.path, str(e)) from None
        animations, sources = read_animations(container)
        return cls(container, animations, sources)

    def read_files(self) -> list[Path]:
        """The input and every file it names by relative URI (buffers and images)."""
        return [self.path] + [p for p, _ in gltf_external_files(self.path)]

    @property
    def binary(self) -> bool:
        """True when the input is a GLB."""
        return self._container.binary

    def mesh_set(self) -> MeshSet:
        """Every mesh the document's nodes draw (:func:`kfusd.io.gltf_mesh.read_meshes`): what the mesh-aware
        bound covers. ``MeshSet.complete`` is False where a primitive could not be read (Draco, meshopt, ...)."""
        return read_meshes(self._container)

    def default_output(self) -> Path:
        """``<stem>.kf.glb`` (or ``.kf.gltf``) beside the input."""
        return self.path.with_name(f"{self.path.stem}.kf{'.glb' if self.binary else '.gltf'}")

    def plan_web(
        self, clip: Clip, web: WebStorage, points: PointSet | None = None, *, times: np.ndarray | None = None
    ) -> WebPlan:
        """How :meth:`save` with ``web`` stores ``clip`` (:func:`kfusd.io.web_plan.plan_web`), measured at
        ``times`` (seconds; default the input's key times of the clip's channels: the original's sample times)
        and their midpoints; pass the result to :meth:`save` as ``plans``."""
        tracks = [t for t in clip.tracks if (clip.name, t.id) in self._sources]
        found = [self._sources[(clip.name, t.id)].times for t in tracks]
        at = times if times is not None else np.unique(np.concatenate(found)) if found else np.zeros(0)
        plan = plan_web(clip, web, at, points, only=tracks)
        if times is not None:  # sizing a candidate (StoredSizes)
            return plan
        return self.as_three_js_shows(plan, web.virtual_distance_m, at, points)

    def as_three_js_shows(
        self, plan: WebPlan, virtual_distance_m: float, at: np.ndarray, points: PointSet | None
    ) -> WebPlan:
        """``plan`` held to what three.js r187 shows between the input and the written output, each played as
        three.js plays it (keys as stored, not renormalized: :func:`kfusd.io.three_playback.written_three_error`)
        at the input's key times ``at``. The report adds the plan's deviation (its keys against the float keys,
        as three.js and as a spec reader play them) to the reduction's error (float keys against the input, as
        kfusd plays them: normalized); where the input's keys are not unit length (SHORT-normalized keys of
        length 1 - 2e-5 under a 2.6 km lever scale the subtree by 5.9 mm in three.js) the output's unit keys can
        play further from the input in three.js than that sum. Then the input's own storage (no quantization)
        is taken where the plan's keys would break the bound in three.js and the input's show less, and the
        deviation is raised so that the sum is what three.js shows (on float rigs three.js's slerpFlat can show a
        hair more than kfusd's slerp between kept keys: then only the figure rises)."""
        import dataclasses

        from kfusd.io.three_playback import written_three_error
        from kfusd.metric import ErrorMeter

        original = next((c for c in self.animations.clips if c.name == plan.clip.name), None)
        if original is None or not len(at):
            return plan
        vd = virtual_distance_m
        shown = written_three_error(original, plan, self._sources, at, vd, points)
        core = ErrorMeter(original, at, vd, points).measure(plan.clip)
        if (
            shown.position_m <= core.position_max_m + plan.deviation_m
            and shown.joint_m <= core.joint_position_max_m + plan.joint_deviation_m
        ):
            return plan
        why = "reported as three.js shows it"
        if shown.position_m - core.position_max_m > plan.budget_m:  # over the bound: the input's storage instead?
            kept = WebPlan(plan.clip, budget_m=plan.budget_m)
            as_read = written_three_error(original, kept, self._sources, at, vd, points)
            if as_read.position_m < shown.position_m:
                plan, shown, why = kept, as_read, "the input's own storage kept"
        deviation = max(plan.deviation_m, shown.position_m - core.position_max_m)
        notes = list(plan.notes)
        if deviation - plan.deviation_m > 0.01 * plan.budget_m:  # more than float noise between the players
            notes.append(
                f"{plan.clip.name}: three.js plays the keys as stored (the input's not unit length) and shows "
                f"{shown.position_m * 1e3:.4g} mm between input and output ({why})"
            )
        return dataclasses.replace(
            plan,
            deviation_m=deviation,
            joint_deviation_m=max(plan.joint_deviation_m, shown.joint_m - core.joint_position_max_m),
            notes=notes,
        )

    def save(
        self,
        clips: list[Clip],
        dest: str | os.PathLike[str],
        *,
        binary: bool | None = None,
        web: WebStorage | None = None,
        plans: dict[str, WebPlan] | None = None,
    ) -> list[Path]:
        """Write a copy of the original with each clip's tracks replacing their channels' samplers.

        Clips are matched by name to the animations read, tracks by id; channels without a given track keep
        their data. ``binary`` None picks the container from ``dest``'s suffix (.glb or .gltf), else keeps the
        input's; False writes ``dest`` as .gltf plus ``<dest stem>.bin`` beside it (see :func:`write_gltf_pair`:
        at every moment the .gltf in place and the .bin it names are one complete output), except where the input
        is a self-contained .gltf (every buffer a data: URI, as Khronos' glTF-Embedded variants): then ``dest``
        alone, its buffer a base64 data: URI of the input's MIME type (:meth:`_embedded_buffer_mime`). A
        ``<dest stem>.bin`` that the input reads is refused (UsageError) unless ``dest`` is the input itself.
        Same input and clips give identical bytes. Returns the files written (``dest`` first). Notes (see
        :attr:`save_notes`) are also appended to ``animations.notes``. ``web``: quantized and/or
        meshopt-compressed animation data (:class:`kfusd.io.web_plan.WebStorage`; default None, stored as read);
        ``plans`` by clip name, from :meth:`plan_web` (else planned here).
        """
        dest = Path(dest)
        if binary is None:
            binary = {".glb": True, ".gltf": False}.get(dest.suffix.lower(), self.binary)
        embedded_mime = None if binary else self._embedded_buffer_mime()
        if not binary and embedded_mime is None:
            self._refuse_overwriting_an_input_buffer(dest.with_suffix(".bin"), dest)
        doc, blob, notes = patch_document(
            self._container.doc, self._container.buffers, self._sources, clips, web=web, plans=plans
        )
        notes += self._uri_notes(doc, dest)
        if binary:
            write_bytes_atomic(dest, to_glb(doc, blob))
            written = [dest]
        elif embedded_mime is not None:
            write_bytes_atomic(dest, to_json(_with_embedded_buffer(doc, blob, embedded_mime) if blob else doc))
            written = [dest]
        else:
            written = write_gltf_pair(dest, doc, blob)
        self.save_notes = notes
        self.animations.notes.extend(n for n in notes if n not in self.animations.notes)
        return written

    def _refuse_overwriting_an_input_buffer(self, bin_path: Path, dest: Path) -> None:
        """UsageError when writing ``bin_path`` would replace a buffer file the input reads (kfusd never modifies
        an input), unless ``dest`` is the input itself (an in-place write replaces its .bin too)."""
        if dest.resolve() == self.path.resolve():
            return
        target = bin_path.resolve()
        for i, buffer in enumerate(self._container.doc.get("buffers") or []):
            uri = buffer.get("uri")
            if not isinstance(uri, str) or uri.startswith("data:"):
                continue
            if (self.path.parent / urllib.parse.unquote(uri)).resolve() == target:
                raise UsageError(
                    dest,
                    f"its buffer {bin_path.name} would replace buffer {i} of the input ({uri!r}); "
                    "choose another output name",
                )

    def _embedded_buffer_mime(self) -> str | None:
        """The MIME type of the input's data: URI buffers when every buffer of the input (meshopt fallback buffers
        aside, which the writer keeps as they are) is a data: URI: that of the first, ``application/octet-stream``
        where it names none (``data:;base64,``). None for a .glb, a .gltf with any file buffer, or no buffers."""
        if self._container.binary:
            return None
        buffers = [b for b in self._container.doc.get("buffers") or [] if not is_meshopt_fallback(b)]
        uris = [b.get("uri") for b in buffers]
        if not uris or not all(isinstance(u, str) and u.startswith("data:") for u in uris):
            return None
        return uris[0][len("data:") :].partition(",")[0].removesuffix(";base64") or "application/octet-stream"

    def _uri_notes(self, doc: dict, dest: Path) -> list[str]:
        """A note when ``dest`` is in another folder and the document names files relative to the input."""
        if dest.resolve().parent == self.path.resolve().parent:
            return []
        external = [
            item["uri"]
            for item in (doc.get("images") or []) + (doc.get("buffers") or [])
            if isinstance(item.get("uri"), str) and not item["uri"].startswith("data:")
        ]
        if not external:
            return []
        return [
            f"{len(external)} file URI(s) such as {external[0]!r} are relative to {self.path.parent}; "
            f"copy them beside {dest.name}"
        ]


def write_gltf_pair(dest: Path, doc: dict, blob: bytes) -> list[Path]:
    """Write ``dest`` (.gltf JSON) and its buffer ``<dest stem>.bin`` so that a process killed at any moment
    leaves the .gltf in place and the .bin it names one complete output, the previous one or the new one.

    Each file is written atomically. With no previous ``dest`` (or no ``<stem>.bin`` yet) the .bin is written
    first, then the .gltf. Otherwise a .gltf naming ``<stem>.bin`` may be in place, which the new .bin must not
    replace under it, so the new pair goes through a hidden buffer first: the new .bin as
    ``.<dest name>.<hash>.bin``, the new .gltf naming it, then the new ``<stem>.bin``, the .gltf naming that,
    and the hidden buffer is removed (with any left by an earlier killed save). A kill in between leaves the new
    .gltf naming the hidden buffer (complete, byte-equal .bin content) until the next save. The finished output
    is the same files as without a previous one. Returns ``[dest, bin]`` (just ``[dest]`` without binary data).
    """
    if not blob:
        write_bytes_atomic(dest, to_json(doc))
        return [dest]
    bin_path = dest.with_suffix(".bin")
    previous = dest.exists()
    two_phase = previous and bin_path.exists()
    if two_phase:
        pending = dest.with_name(f".{dest.name}.{hashlib.sha256(blob).hexdigest()[:16]}.bin")
        write_bytes_atomic(pending, blob)
        write_bytes_atomic(dest, to_json(_with_buffer_uri(doc, pending.name)))
    write_bytes_atomic(bin_path, blob)
    write_bytes_atomic(dest, to_json(_with_buffer_uri(doc, bin_path.name)))
    if previous:
        for stale in dest.parent.glob(f".{glob.escape(dest.name)}.*.bin"):
            if _PENDING_HASH.fullmatch(stale.name[len(dest.name) + 2 : -len(".bin")]):
                with contextlib.suppress(FileNotFoundError):
                    stale.unlink()
    return [dest, bin_path]


_PENDING_HASH = re.compile(r"[0-9a-f]{16}")


def _with_buffer_uri(doc: dict, name: str) -> dict:
    """``doc`` with buffer 0 pointing at the file ``name`` beside it (``uri`` first, as glTF exporters write)."""
    buffer = doc["buffers"][0]
    buffers = [{"uri": urllib.parse.quote(name), **{k: v for k, v in buffer.items() if k != "uri"}}]
    return {**doc, "buffers": buffers + doc["buffers"][1:]}


def _with_embedded_buffer(doc: dict, blob: bytes, mime: str) -> dict:
    """``doc`` with buffer 0 holding ``blob`` as a base64 data: URI of type ``mime`` (``uri`` first)."""
    buffer = doc["buffers"][0]
    uri = f"data:{mime};base64,{base64.b64encode(blob).decode('ascii')}"
    buffers = [{"uri": uri, **{k: v for k, v in buffer.items() if k != "uri"}}]
    return {**doc, "buffers": buffers + doc["buffers"][1:]}


def open_gltf(path: str | os.PathLike[str]) -> GltfDocument:
    """Shorthand for :meth:`GltfDocument.open`."""
    return GltfDocument.open(path)
