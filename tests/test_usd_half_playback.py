"""Issue 17.3: kfusd plays half-precision USD tracks as usd-core does, so the verified bound holds as UsdSkel
plays the output (a rig with noisy ``half3`` scales, compared with ``UsdSkel.SkeletonQuery`` at every original
time code and every midpoint)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from builders.usd import half_scale_chain
from pxr import Sdf, Usd, UsdGeom, UsdSkel, Vt

from kfusd.api import compress
from kfusd.interpolate import half_lerp
from kfusd.io import open_document
from kfusd.metric import measure
from kfusd.model import Kind

JOINTS = ["a", "a/b", "a/b/c", "a/b/c/d", "a/b/c/d/e"]
FRAMES = 181
BOUND_M = 1e-3


def _noisy_rig(path: Path, seed: int, scale_noise: float = 2e-4, rotation_noise: float = 1e-3) -> Path:
    """A 5-joint chain of 0.4 m bones (metres), 181 frames at 60 fps: smooth swings with a little rotation noise,
    and half3 scales 1 + N(0, 0.0002) on every joint at every frame (most round to 1 or one half step off)."""
    rng = np.random.default_rng(seed)
    t = np.arange(FRAMES)[:, None] / 60.0
    j = np.arange(len(JOINTS))[None, :]
    half = 0.3 * np.sin(2.0 * t + j) + rng.normal(0, rotation_noise, (FRAMES, len(JOINTS)))
    return half_scale_chain(path, JOINTS, half, 1.0 + rng.normal(0, scale_noise, (FRAMES, len(JOINTS), 3)))


def _points(path: Path, codes: np.ndarray) -> np.ndarray:
    """(T, J, 4, 3) metres: each joint and its 3 virtual points 10 cm along its axes, as UsdSkel plays them."""
    stage = Usd.Stage.Open(str(path))
    query = UsdSkel.Cache().GetSkelQuery(UsdSkel.Skeleton(stage.GetPrimAtPath("/Rig/Skel")))
    local = np.array([[0, 0, 0, 1], [0.1, 0, 0, 1], [0, 0.1, 0, 1], [0, 0, 0.1, 1]], dtype=np.float64)
    out = []
    for c in codes:
        xf = np.asarray(query.ComputeJointWorldTransforms(UsdGeom.XformCache(float(c))), dtype=np.float64)
        out.append(np.einsum("pc,jcd->jpd", local, xf)[..., :3])
    return np.asarray(out)


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> list[tuple[Path, Path, float]]:
    """Three noisy rigs compressed at 1 mm (joints and virtual points): (input, output, reported error m)."""
    folder = tmp_path_factory.mktemp("half")
    out = []
    for seed in range(3):
        src = _noisy_rig(folder / f"rig{seed}.usda", seed)
        dest = folder / f"rig{seed}.kf.usda"
        report = compress(src, dest, report=False, max_error="1mm", bound="joints")
        out.append((src, dest, float(report.max_error_m)))
    return out


def test_usdskel_plays_the_output_within_the_bound_at_every_original_time(runs) -> None:
    codes = np.arange(FRAMES, dtype=np.float64)
    for src, dest, reported in runs:
        played = np.linalg.norm(_points(src, codes) - _points(dest, codes), axis=-1).max()
        assert played <= BOUND_M * (1 + 1e-6), f"{dest.name}: UsdSkel plays it {played * 1e3:.4f} mm off"
        # the reported error is the one UsdSkel shows (kfusd keeps virtual points 10 cm away in world metres,
        # this check scales them with the joint: 1 + 0.0002 apart)
        assert reported == pytest.approx(played, rel=2e-3), (reported, played)


def test_kfusd_plays_every_midpoint_as_usdskel_does(runs) -> None:
    """Between samples both files play interpolated, rounded halves: kfusd's metric measures there what UsdSkel
    shows (joint origins; the bound itself is kept at the original times)."""
    codes = np.arange(FRAMES - 1, dtype=np.float64) + 0.5
    for src, dest, _ in runs:
        original = open_document(src).animations.clips[0]
        reduced = open_document(dest).animations.clips[0]
        measured = measure(original, reduced, times=codes / 60.0).joint_position_max_m
        played = np.linalg.norm(_points(src, codes)[:, :, 0] - _points(dest, codes)[:, :, 0], axis=-1).max()
        assert measured == pytest.approx(played, abs=2e-7), (measured, played)  # quatf slerp runs in float32
        assert played <= 1.25 * BOUND_M, f"{dest.name}: {played * 1e3:.4f} mm at a midpoint"


def test_half_lerp_is_what_usd_core_returns(tmp_path: Path) -> None:
    rng = np.random.default_rng(5)
    stage = Usd.Stage.CreateInMemory()
    prim = stage.DefinePrim("/P")
    vec = prim.CreateAttribute("v", Sdf.ValueTypeNames.Half3Array)
    sca = prim.CreateAttribute("w", Sdf.ValueTypeNames.HalfArray)
    v0 = np.vstack([[[1.0, 1.0, 1.0]], 1 + rng.normal(0, 3e-3, (999, 3))]).astype(np.float16)
    v1 = np.vstack([[[1.00098, 1.0, 1.0]], 1 + rng.normal(0, 3e-3, (999, 3))]).astype(np.float16)
    w0 = rng.uniform(-1, 1, 1000).astype(np.float16)
    w1 = rng.uniform(-1, 1, 1000).astype(np.float16)
    for attr, a, b, vt in ((vec, v0, v1, Vt.Vec3hArray), (sca, w0, w1, Vt.HalfArray)):
        attr.Set(vt.FromNumpy(a), 0.0)
        attr.Set(vt.FromNumpy(b), 7.0)
    for code in (0.5, 2.3, 3.5, 6.9):
        s = np.full((1000, 1), code / 7.0)
        got = np.asarray(vec.Get(code), dtype=np.float64)
        assert np.array_equal(half_lerp(Kind.SCALE, v0.astype(np.float64), v1.astype(np.float64), s), got)
        got = np.asarray(sca.Get(code), dtype=np.float64)
        assert np.array_equal(half_lerp(Kind.WEIGHTS, w0.astype(np.float64), w1.astype(np.float64), s[:, 0]), got)
    # the example: a lerp between 1.0 and 1.00098 reads back as exactly 1.0 halfway
    assert np.asarray(vec.Get(3.5))[0, 0] == 1.0
