"""The USD reader's and writer's batched paths (issue 17's USD speed) give what the per-sample paths gave.

The references below are the per-sample code the batched code replaced (kfusd 60e5550): one ``Get`` and one
check per time code, one nearest-original search per key time, one float conversion per written sample. Each
test compares the batched code with its reference on real usd-core stages: the values read at every time code,
the error a bad sample gives (the first bad sample in time order), the time codes a key time maps to, and the
written usda text.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from builders.usd import JOINTS, author_animation, author_skeleton, new_stage
from pxr import Sdf, Usd, UsdSkel, Vt

from kfusd.errors import InputError
from kfusd.io import usd_read, usd_write
from kfusd.io.usd import UsdDocument
from kfusd.model import Kind

FRAMES = 40


# --------------------------------------------------------------------------------------------- references


def reference_samples(attr: Usd.Attribute, comps: int, kind: Kind, where: str) -> np.ndarray:
    """The per-sample read: (T, E, C) float64, or InputError's message (the old check order) as ValueError."""
    out = []
    for code in attr.GetTimeSamples():
        at = f"{where} at time {code:g}"
        arr = np.asarray(attr.Get(code), dtype=np.float64).reshape(-1, comps)
        if out and len(arr) != len(out[0]):
            raise ValueError(f"{at}: {len(arr)} values for {len(out[0])} joints")
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"{at}: NaN or infinite value")
        if kind is Kind.ROTATION and arr.size and np.min(np.linalg.norm(arr, axis=1)) < 1e-6:
            raise ValueError(f"{at}: zero-length quaternion (element {int(np.argmin(np.linalg.norm(arr, axis=1)))})")
        out.append(arr)
    return np.stack(out)


def reference_codes(channel, seconds: np.ndarray, tcps: float) -> tuple[np.ndarray, np.ndarray]:
    """The per-key-time nearest-original search (usd_write._codes_for before it was vectorized)."""
    codes = np.asarray(seconds, dtype=np.float64) * tcps
    original = np.full(len(codes), -1, dtype=np.int64)
    idx = np.searchsorted(channel.seconds, seconds)
    for i, (s, k) in enumerate(zip(seconds, idx, strict=True)):
        best, best_d = -1, np.inf
        for c in (k - 1, k):
            if 0 <= c < len(channel.seconds):
                d = abs(channel.seconds[c] - s) * tcps
                if d < best_d:
                    best, best_d = c, d
        tol = max(1e-9, 16 * float(np.spacing(abs(codes[i]))))
        if best >= 0 and best_d <= tol:
            codes[i] = channel.codes[best]
            original[i] = best
    return codes, original


def reference_apply(layer: Sdf.Layer, edits: list[usd_write.Edit]) -> None:
    """The per-sample write (usd_write.apply_edits before one conversion per attribute)."""
    with Sdf.ChangeBlock():
        for e in edits:
            vt_type = e.type_name.type.pythonClass
            dtype = usd_write._DTYPES[str(e.type_name)]
            for t in layer.ListTimeSamplesForPath(e.spec_path):
                layer.EraseTimeSample(e.spec_path, t)
            for code, arr in zip(e.codes, e.values, strict=True):
                a = arr[:, 0] if arr.shape[1] == 1 else arr
                layer.SetTimeSample(e.spec_path, code, vt_type.FromNumpy(np.ascontiguousarray(a, dtype=dtype)))
        for e in edits:
            usd_write._record_prior(layer.GetPrimAtPath(e.spec_path.GetPrimPath()), e.prior)


# --------------------------------------------------------------------------------------------- stages


def rig(path: Path, codes: list[float], tcps: float = 30.0) -> Path:
    """A four-joint rig (quatf rotations, float3 translations, half3 scales, float weights) sampled at ``codes``."""
    stage = new_stage(path, tcps)
    UsdSkel.Root.Define(stage, "/Char")
    author_skeleton(stage, "/Char/Skel", JOINTS, "/Char/Skel/Anim")
    anim = author_animation(stage, "/Char/Skel/Anim", JOINTS, codes)
    anim.CreateBlendShapesAttr(["smile", "blink"])
    weights = anim.CreateBlendShapeWeightsAttr()
    for i, c in enumerate(codes):
        weights.Set(Vt.FloatArray([0.5 + 0.4 * np.sin(0.3 * i), 0.01 * i]), float(c))
    stage.GetRootLayer().Save()
    return path


@pytest.fixture(scope="module")
def shot(tmp_path_factory) -> Path:
    # irregular codes (one of them not representable in binary) so that every code is read as authored
    codes = [1.0 + 1.5 * i + (0.1 if i % 7 == 3 else 0.0) for i in range(FRAMES)]
    return rig(tmp_path_factory.mktemp("usdspeed") / "shot.usda", codes)


def _corrupt(src: Path, dest: Path, edits: dict[tuple[str, int], object]) -> Path:
    """A copy of ``src`` with the sample ``i`` of attribute ``name`` replaced, per ``(name, i): value``."""
    layer = Sdf.Layer.FindOrOpen(str(src))
    out = Sdf.Layer.CreateNew(str(dest))
    out.TransferContent(layer)
    for (name, i), value in edits.items():
        path = Sdf.Path(f"/Char/Skel/Anim.{name}")
        code = sorted(out.ListTimeSamplesForPath(path))[i]
        out.SetTimeSample(path, code, value)
    out.Save()
    return dest


# --------------------------------------------------------------------------------------------- read


def test_read_equals_every_get(shot: Path) -> None:
    doc = UsdDocument.open(shot)
    stage = Usd.Stage.Open(str(shot))
    anim = stage.GetPrimAtPath("/Char/Skel/Anim")
    clip = doc.animations.clips[0]
    for name, comps, kind in (
        ("rotations", 4, Kind.ROTATION),
        ("translations", 3, Kind.TRANSLATION),
        ("scales", 3, Kind.SCALE),
        ("blendShapeWeights", 1, Kind.WEIGHTS),
    ):
        attr = anim.GetAttribute(name)
        expected = reference_samples(attr, comps, kind, name)
        channel = doc._channels[f"/Char/Skel/Anim.{name}"]
        assert np.array_equal(channel.codes, np.asarray(attr.GetTimeSamples()))
        assert np.array_equal(channel.values, expected)
        for t in clip.tracks:
            if t.group == channel.group:
                want = expected[:, :, 0] if kind is Kind.WEIGHTS else expected[:, JOINTS.index(t.id.split(":")[-1])]
                assert np.array_equal(t.values, want), t.id


ZERO_Q = Vt.QuatfArray.FromNumpy(np.array([[0, 0, 0, 1]] * 3 + [[0, 0, 0, 0]], dtype=np.float32))
NAN_V = Vt.Vec3fArray.FromNumpy(np.array([[0, 0, 0], [np.nan, 0, 0], [0, 0, 0], [0, 0, 0]], dtype=np.float32))
NAN_Q = Vt.QuatfArray.FromNumpy(np.array([[0, 0, 0, 1], [np.nan, 0, 0, 1], [0, 0, 0, 1], [0, 0, 0, 1]], np.float32))
SHORT_Q = Vt.QuatfArray.FromNumpy(np.array([[0, 0, 0, 1]] * 2, dtype=np.float32))

BAD = {
    "zero quaternion before a NaN": ({("rotations", 3): ZERO_Q, ("rotations", 7): NAN_Q}, "rotations", 3),
    "NaN before a zero quaternion": ({("rotations", 9): ZERO_Q, ("rotations", 2): NAN_Q}, "rotations", 2),
    "NaN before a short array": ({("rotations", 5): SHORT_Q, ("rotations", 2): NAN_Q}, "rotations", 2),
    "short array before a NaN": ({("rotations", 2): SHORT_Q, ("rotations", 5): NAN_Q}, "rotations", 2),
    "NaN in the last sample": ({("translations", FRAMES - 1): NAN_V}, "translations", FRAMES - 1),
    "zero quaternion in the first sample": ({("rotations", 0): ZERO_Q}, "rotations", 0),
}


@pytest.mark.parametrize("block", [None, 40], ids=["one block", "blocks of 40 numbers"])
@pytest.mark.parametrize("case", BAD)
def test_first_bad_sample_is_named(shot: Path, tmp_path: Path, case: str, block: int | None, monkeypatch) -> None:
    if block is not None:  # the checks run block by block over the samples (40 numbers: 2-3 samples a block)
        monkeypatch.setattr(usd_read, "_CHECK_BLOCK", block)
    edits, name, index = BAD[case]
    bad = _corrupt(shot, tmp_path / "bad.usda", edits)
    stage = Usd.Stage.Open(str(bad))
    attr = stage.GetPrimAtPath("/Char/Skel/Anim").GetAttribute(name)
    comps, kind = (4, Kind.ROTATION) if name == "rotations" else (3, Kind.TRANSLATION)
    with pytest.raises(ValueError) as ref:
        reference_samples(attr, comps, kind, f"/Char/Skel/Anim.{name}")
    assert f"at time {attr.GetTimeSamples()[index]:g}:" in str(ref.value)
    with pytest.raises(InputError) as got:
        UsdDocument.open(bad)
    assert got.value.problem == str(ref.value)


# --------------------------------------------------------------------------------------------- write


def test_codes_for_equals_per_time_search(shot: Path) -> None:
    doc = UsdDocument.open(shot)
    channel = doc._channels["/Char/Skel/Anim.rotations"]
    tcps = 30.0
    rng = np.random.default_rng(17)
    s = channel.seconds
    # original times (exact, and off by less and by more than the tolerance), midpoints, times outside the range
    i = np.arange(len(s))
    times = np.concatenate(
        [
            s[i % 5 == 0],
            s[i % 5 == 1] + rng.choice([-1, 1], int(np.sum(i % 5 == 1))) * 2e-12,
            s[i % 5 == 2] + 5e-9,
            0.5 * (s[:-1] + s[1:])[i[:-1] % 5 == 3],
            [s[0] - 1.0, s[-1] + 1.0],
        ]
    )
    times = np.sort(times)
    got = usd_write._codes_for(channel, times, tcps)
    want = reference_codes(channel, times, tcps)
    assert np.array_equal(got[0], want[0]) and np.array_equal(got[1], want[1])
    assert (want[1] >= 0).sum() > len(s) // 3 and (want[1] < 0).sum() > 5  # both kinds of times were tried


@pytest.mark.parametrize("suffix", [".usda", ".usdc"])
def test_written_layer_equals_per_sample_write(shot: Path, tmp_path: Path, suffix: str) -> None:
    """Thin the rig (every third key, a few new times, new values) and write it: the file's bytes equal those of
    the per-sample write, and every written sample reads back as the float32/half it was stored as."""
    src = tmp_path / f"in{suffix}"
    Sdf.Layer.FindOrOpen(str(shot)).Export(str(src))
    doc = UsdDocument.open(src)
    clip = doc.animations.clips[0]
    rng = np.random.default_rng(3)
    tracks = []
    for t in clip.tracks:
        keep = np.zeros(t.keys, dtype=bool)
        keep[::3] = True
        keep[-1] = True
        sub = t.subset(keep)
        times = np.union1d(sub.times, 0.5 * (t.times[1:4] + t.times[2:5]))
        values = np.asarray([t.values[np.argmin(np.abs(t.times - x))] for x in times]) + rng.normal(
            0, 1e-3, (len(times), t.values.shape[1])
        )
        tracks.append(t.with_keys(times, values))
    thinned = clip.with_tracks(tracks)
    samples = usd_write.samples_for_clips(doc._channels, doc._groups, [thinned], 30.0)
    assert len(samples) == 4
    dest = tmp_path / f"out{suffix}"
    the_plan = usd_write.plan(doc.stage, samples, dest, False, doc._channels)
    assert the_plan.root_edits and not the_plan.copies

    expected = Sdf.Layer.CreateAnonymous(suffix)
    expected.TransferContent(doc.stage.GetRootLayer())
    reference_apply(expected, the_plan.root_edits)
    assert expected.Export(str(tmp_path / f"expected{suffix}"), comment="")
    assert doc.save([thinned], dest) == [dest]
    assert dest.read_bytes() == (tmp_path / f"expected{suffix}").read_bytes()

    stage = Usd.Stage.Open(str(dest))
    out = stage.GetPrimAtPath("/Char/Skel/Anim")
    for smp in samples:
        attr = out.GetAttribute(smp.channel.group.rsplit(".", 1)[1])
        dtype = usd_write._DTYPES[str(attr.GetTypeName())]
        assert np.array_equal(attr.GetTimeSamples(), smp.codes)
        for code, values in zip(smp.codes, smp.values, strict=True):
            read = np.asarray(attr.Get(code)).reshape(values.shape)
            assert read.dtype == dtype and np.array_equal(read, values.astype(dtype)), (attr.GetName(), code)
