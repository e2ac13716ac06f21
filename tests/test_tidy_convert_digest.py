"""``kfusd convert`` (and compress to another format) records the digest of the keys it wrote in the provenance
(``keys_sha256``, :mod:`kfusd.provenance`), as the glTF and USD adapters do: a converted output compressed again
is trusted as verified, with no "unverified" note, and an edit of its keys is caught."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from builders.convert import make_bvh

from kfusd.api import compress
from kfusd.convert import convert, write_gltf, write_usd
from kfusd.io import open_document
from kfusd.model import Clip, Interpolation, Joint, Kind, Skeleton, Track
from kfusd.provenance import DIGEST_KEY

PRIOR = {"version": 1, "max_error_m": 0.002, "error_m": 0.0005, "weights_error": 0.0, "sample_rate_hz": 30.0}

UNVERIFIED = "no digest of the keys"
MISMATCH = "does not match the keys"


@pytest.fixture(scope="module")
def bvh(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("tidy_digest") / "walk.bvh"
    path.write_text(make_bvh(frames=40))
    return path


def _read(path: Path) -> tuple[list[Clip], list[str]]:
    doc = open_document(path)
    return doc.animations.clips, doc.animations.notes


@pytest.mark.parametrize("suffix", [".glb", ".gltf", ".usda"])
def test_a_converted_output_records_a_digest_its_reader_verifies(bvh: Path, suffix: str) -> None:
    dest = bvh.with_name(f"walk{suffix}")
    convert(bvh, dest)
    clips, notes = _read(dest)
    assert clips[0].prior is not None and len(clips[0].prior.get(DIGEST_KEY) or "") == 64, clips[0].prior
    assert not [n for n in notes if UNVERIFIED in n or MISMATCH in n], notes


def test_recompressing_a_converted_output_gives_no_unverified_note(bvh: Path, tmp_path: Path) -> None:
    """The issue: a converted .glb compressed again said its provenance was trusted unverified (fails on the base)."""
    src = bvh.with_name("walk_again.glb")
    convert(bvh, src)
    report = compress(src, tmp_path / "walk.kf.glb", report=False, max_error="1mm")
    messages = [w["message"] for w in report.data["warnings"]]
    assert not [m for m in messages if UNVERIFIED in m or MISMATCH in m], messages
    assert report.max_error_m is not None and report.max_error_m <= 0.001 + 1e-9


def _every_kind_clip() -> Clip:
    """Rotations (CUBICSPLINE, with tangents), a translation (STEP), a scale and morph weights (LINEAR), each
    keyed at its own times: every layout the converters' digests hash."""
    skeleton = Skeleton([Joint("root", -1), Joint("arm", 0, translation=np.array([0.0, 0.3, 0.0]))])
    t = np.arange(12) / 30.0
    angle = 0.4 * np.sin(3 * t)
    q = np.stack([np.sin(angle / 2), np.zeros_like(t), np.zeros_like(t), np.cos(angle / 2)], axis=1)
    tangents = np.full_like(q, 0.01)
    tracks = [
        Track(
            "root.rotation",
            0,
            Kind.ROTATION,
            t,
            q,
            Interpolation.CUBICSPLINE,
            in_tangents=tangents,
            out_tangents=tangents,
        ),
        Track("root.translation", 0, Kind.TRANSLATION, t[::2], np.c_[t[::2], t[::2], t[::2]], Interpolation.STEP),
        Track("arm.scale", 1, Kind.SCALE, t[::3], np.ones((len(t[::3]), 3)) * 1.25),
        Track("arm.weights", 1, Kind.WEIGHTS, t, np.c_[0.5 + 0.5 * np.sin(t), 0.5 - 0.5 * np.sin(2 * t)]),
    ]
    return Clip("every", skeleton, tracks, frame_rate=30.0, prior=PRIOR)


@pytest.mark.parametrize("suffix", [".glb", ".usda"])
def test_the_digest_covers_every_track_layout_the_converters_write(tmp_path: Path, suffix: str) -> None:
    dest = tmp_path / f"every{suffix}"
    (write_gltf if suffix == ".glb" else write_usd)(_every_kind_clip(), dest)
    clips, notes = _read(dest)
    assert clips[0].prior is not None and DIGEST_KEY in clips[0].prior, (clips[0].prior, notes)
    assert not [n for n in notes if UNVERIFIED in n or MISMATCH in n], notes
    assert {t.kind for t in clips[0].tracks} >= {Kind.ROTATION, Kind.TRANSLATION, Kind.SCALE}


def test_an_edit_of_a_converted_outputs_keys_drops_its_provenance(bvh: Path, tmp_path: Path) -> None:
    """The digest is of the keys written: a converted USD whose sample another tool changed is measured as a new
    source (a warning), not trusted."""
    from pxr import Sdf, Usd, Vt

    dest = tmp_path / "walk.usda"
    convert(bvh, dest)
    stage = Usd.Stage.Open(str(dest))
    anim = next(p for p in stage.Traverse() if p.GetTypeName() == "SkelAnimation")
    attr = anim.GetAttribute("rotations")
    code = attr.GetTimeSamples()[3]
    value = np.asarray(attr.Get(code)).copy()
    value[0] = [0.0, 0.0, 0.0, 1.0]
    attr.Set(Vt.QuatfArray.FromNumpy(value.astype(np.float32)), code)
    stage.GetRootLayer().Save()
    Sdf.Layer.Find(str(dest)).Reload(force=True)
    clips, notes = _read(dest)
    assert clips[0].prior is None and [n for n in notes if MISMATCH in n], notes
