"""USD blend-shape inbetweens (QA Q10): kfusd's morph model and bound follow UsdSkel's sub-shape curve.

UsdSkel (usd-core's BlendShapeQuery + SkinningQuery) is the judge: the points kfusd's model deforms equal
UsdSkel's at weights inside, between and past the inbetweens, and after ``compress`` the worst vertex kfusd
reports is at least what UsdSkel shows at every original sample, and within the bound.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
from pxr import Usd, UsdGeom, UsdSkel, Vt

import kfusd
from kfusd import mesh as mesh_model
from kfusd.io.usd_mesh import read_usd_meshes

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "bench"))

import qa2_usd  # noqa: E402


def _usdskel_points(shape_prim: Usd.Prim, weights: list[float]) -> np.ndarray:
    """UsdSkel's deformed rest points of the mesh ``shape_prim`` at blend-shape ``weights``."""
    query = UsdSkel.BlendShapeQuery(UsdSkel.BindingAPI(shape_prim))
    sub_w, bs_i, sub_i = query.ComputeSubShapeWeights(Vt.FloatArray(weights))
    pts = UsdGeom.Mesh(shape_prim).GetPointsAttr().Get()
    query.ComputeDeformedPoints(
        sub_w, bs_i, sub_i, query.ComputeBlendShapePointIndices(), query.ComputeSubShapePointOffsets(), pts
    )
    return np.asarray(pts, dtype=np.float64)


@pytest.fixture(scope="module")
def stage_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The qa2 ribbon with 3 blend shapes, each with an inbetween at 0.2 moving 5x the full shape; a second
    (negative) inbetween added on the first shape."""
    path = qa2_usd.build(tmp_path_factory.mktemp("ib") / "ib.usda", "inbetweens_big", frames=21)
    stage = Usd.Stage.Open(str(path))
    for prim in stage.Traverse():
        if prim.IsA(UsdSkel.BlendShape):
            shape = UsdSkel.BlendShape(prim)
            full = np.asarray(shape.GetOffsetsAttr().Get())
            shape.CreateInbetween("neg").SetWeight(-0.4)
            shape.GetInbetween("neg").SetOffsets(Vt.Vec3fArray.FromNumpy((full[:, [1, 2, 0]] * 2).astype(np.float32)))
            break
    stage.GetRootLayer().Save()
    return path


def test_the_morph_model_deforms_as_usdskel_with_inbetweens(stage_path: Path) -> None:
    sets, _ = read_usd_meshes(stage_path)
    mesh = next(m for s in sets.values() for m in s.meshes if m.morph is not None)
    assert getattr(mesh.morph, "inbetweens", None), "inbetweens not read"
    stage = Usd.Stage.Open(str(stage_path))  # held: a prim does not keep its stage alive
    prim = stage.GetPrimAtPath(mesh.key)
    k = len(mesh.morph.deltas)
    for w in (-1.0, -0.4, -0.1, 0.0, 0.1, 0.2, 0.5, 1.0, 1.3):
        weights = np.full((1, k), w)
        ours = mesh_model.morphed_positions(mesh, weights)[0]
        np.testing.assert_allclose(ours, _usdskel_points(prim, [w] * k), atol=1e-5, err_msg=f"weight {w}")
    # the bound's metres per unit weight: the steepest segment (0 -> 0.2 moves 5x the full shape: 25x per unit)
    full = np.linalg.norm(mesh.morph.deltas, axis=2).max(axis=1)
    assert np.all(mesh_model.unit_weight_lengths(mesh.morph).max(axis=1) >= 25 * full * (1 - 1e-6))


def test_compress_reports_at_least_what_usdskel_shows_and_stays_within(stage_path: Path, tmp_path: Path) -> None:
    out = tmp_path / "ib.kf.usda"
    report = kfusd.compress_asset(stage_path, out, report=False).data
    bound = report["options"]["bounds"][0]["max_error_m"]
    reported = report["summary"]["max_vertex_error_mm"] * 1e-3
    shown = qa2_usd.compare(stage_path, out)["samples"]["point_max_mm"] * 1e-3
    # UsdSkel deforms float32 points (an ulp is 0.12-0.24 um at 1-2 m): 1 um of evaluation noise allowed
    assert shown <= reported + 1e-6, f"UsdSkel {shown * 1e3:.4f} mm, reported {reported * 1e3:.4f} mm"
    assert shown <= bound + 1e-6, f"UsdSkel {shown * 1e3:.3f} mm at a {bound * 1e3:.3f} mm bound"
