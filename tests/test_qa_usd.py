"""QA: USD half3 scales as UsdSkel plays them between the original samples (docs/qa.md, D3).

A 5-joint chain of 0.4 m bones with smooth half3 scales 1 +- 0.05 (squash and stretch), 121 frames at 60 fps,
thinned at the default bound; UsdSkel.SkeletonQuery plays input and output at every original time code and
every midpoint (the standard tests/test_usd_half_playback.py states). Joint origins only: kfusd's virtual points
sit 10 cm from the joint in world metres, not 10 cm in the joint's (scaled) local space.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from builders.usd import half_scale_chain
from pxr import Usd, UsdGeom, UsdSkel

import kfusd

JOINTS = ["a", "a/b", "a/b/c", "a/b/c/d", "a/b/c/d/e"]
FRAMES = 121


def stretchy_chain(path: Path) -> Path:
    t = np.arange(FRAMES)[:, None] / 60.0
    j = np.arange(len(JOINTS))[None, :]
    scale = np.repeat((1.0 + 0.05 * np.sin(1.5 * t + j))[..., None], 3, axis=2)
    return half_scale_chain(path, JOINTS, 0.3 * np.sin(2.0 * t + j), scale)


def joint_origins(path: Path, codes: np.ndarray) -> np.ndarray:
    """(T, J, 3) metres, as UsdSkel plays the file."""
    stage = Usd.Stage.Open(str(path))
    query = UsdSkel.Cache().GetSkelQuery(UsdSkel.Skeleton(stage.GetPrimAtPath("/Rig/Skel")))
    return np.array(
        [np.asarray(query.ComputeJointWorldTransforms(UsdGeom.XformCache(float(c))), float)[:, 3, :3] for c in codes]
    )


@pytest.fixture(scope="module")
def chain(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, float]:
    work = tmp_path_factory.mktemp("qa_half")
    src = stretchy_chain(work / "chain.usda")
    out = work / "chain.kf.usda"
    report = kfusd.compress_asset(src, out, report=False, bound="joints")
    bound = report.data["options"]["bounds"][0]["max_error_m"]
    return src, out, bound


def test_half_scales_within_the_bound_at_original_samples(chain) -> None:
    src, out, bound = chain
    codes = np.arange(FRAMES, dtype=float)
    worst = np.linalg.norm(joint_origins(src, codes) - joint_origins(out, codes), axis=-1).max()
    assert worst <= bound * (1 + 1e-6)


@pytest.mark.xfail(
    strict=True,
    reason="D3: kfusd verifies USD at the original time codes only; between them usd-core rounds each interpolated "
    "half3 scale to half, and the input's and output's roundings differ by a half step, which a 0.4 m bone "
    "carries down the chain: 2.4 mm at code 23.5 against a 0.83 mm bound",
)
def test_half_scales_within_the_bound_between_samples(chain) -> None:
    src, out, bound = chain
    codes = np.arange(FRAMES - 1, dtype=float) + 0.5
    worst = np.linalg.norm(joint_origins(src, codes) - joint_origins(out, codes), axis=-1).max()
    assert worst <= bound * 1.05, f"UsdSkel at midpoints: {worst * 1e3:.3f} mm, bound {bound * 1e3:.3f} mm"
