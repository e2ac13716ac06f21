"""Issue 13's table with the real client: what kfusd reports beside what three.js r187 shows.

For each file: ``kfusd compress IN -o OUT --max-error 1mm`` (the CLI, as a user runs it), then
tests/node/three_vertices.mjs plays the original and the output with three.js (GLTFLoader + MeshoptDecoder,
AnimationMixer) at every original key time and midpoint of every animation and compares every mesh vertex
(skinned and morphed, ``getVertexPosition``) and every node in world space. Also printed: kfusd's own numpy
playback of the vertices (:mod:`kfusd.mesh`) on the same times, which must agree with three.js.

Files: the skinned and morphed corpus glTFs, a Mixamo-style scaled CesiumMan (skeleton under a 0.01 node,
translations x100) and a rigid scene under a 0.0254 root, both built by tests/builders/scaled_rigs.py. Then the
skinned corpus USD files, whose vertices are played by kfusd.mesh (equal to UsdSkel's own skinning, see
tests/test_mesh.py) at every original sample time and midpoint.

    python bench/vertex_error.py [--max-error 1mm] [--json OUT.json]

A second table puts the cost of the honest bound beside: keys, animation bytes and seconds of the CLI with
``--bound joints`` (joints and virtual points) and with its mesh-aware default, each with three.js's worst vertex.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

from builders.scaled_rigs import rigid_scaled_scene, scaled_cesium_man  # noqa: E402

from kfusd.io.gltf import GltfDocument  # noqa: E402
from kfusd.io.gltf_mesh import read_gltf_meshes  # noqa: E402
from kfusd.mesh import mesh_world_positions  # noqa: E402

CORPUS = Path(os.environ.get("KFUSD_CORPUS", ROOT.parent / "shared" / "corpus"))
NODE_MODULES = Path(os.environ.get("KFUSD_NODE_MODULES", ROOT / "tools" / "node_modules"))
SCRIPT = ROOT / "tests" / "node" / "three_vertices.mjs"
USD_FILES = [
    "CesiumMan.usdz",
    "RiggedSimple.usdz",
    "RiggedFigure.usdz",
    "openusd_bakeSkinning_lbs.usda",
    "SoC-ElephantWithMonochord.usdc",
]
CORPUS_FILES = [
    "CesiumMan.glb",
    "Fox.glb",
    "RiggedFigure.glb",
    "RiggedSimple.glb",
    "SimpleSkin.gltf",
    "AnimatedMorphCube.glb",
    "MorphStressTest.glb",
]


def times_of(path: Path) -> dict[int, list[float]]:
    """Every original key time and the midpoints between consecutive ones, per animation."""
    out = {}
    for a, clip in enumerate(GltfDocument.open(path).animations.clips):
        keys = clip.sample_times()
        out[a] = np.unique(np.concatenate([keys, (keys[1:] + keys[:-1]) / 2])).tolist()
    return out


def numpy_vertex_error(original: Path, reduced: Path, times: dict[int, list[float]]) -> float:
    """kfusd's own playback (kfusd.mesh) of the worst vertex distance, metres."""
    meshes = read_gltf_meshes(original)
    a, b = GltfDocument.open(original).animations.clips, GltfDocument.open(reduced).animations.clips
    worst = 0.0
    for i, t in times.items():
        pa = mesh_world_positions(meshes, a[i], np.asarray(t))
        pb = mesh_world_positions(meshes, b[i], np.asarray(t))
        for name in pa:
            worst = max(worst, float(np.linalg.norm(pa[name] - pb[name], axis=2).max()))
    return worst


def run(path: Path, out_dir: Path, max_error: str, bound: str = "mesh") -> dict:
    """The CLI with ``--bound bound`` (mesh: the default), then three.js and kfusd.mesh play both files."""
    out = out_dir / f"{path.stem}.{bound}{path.suffix}"
    report = out_dir / f"{path.stem}.{bound}.report.json"
    cmd = [sys.executable, "-m", "kfusd", "compress", str(path), "-o", str(out), "--max-error", max_error]
    cmd += ["--bound", bound]
    proc = subprocess.run(cmd + ["--report", str(report), "-q"], capture_output=True, text=True)
    if proc.returncode != 0:
        return {"file": path.name, "error": proc.stderr.strip()[-300:]}
    rep = json.loads(report.read_text())
    anim_bytes = rep["output"]["animation_bytes"]["bytes"]
    weights = max((a["error"].get("weights", {}).get("max") or 0.0 for a in rep["animations"]), default=0.0)
    times = times_of(path)
    request = out_dir / f"{path.stem}.times.json"
    request.write_text(json.dumps({str(a): t for a, t in times.items()}))
    three = subprocess.run(
        ["node", str(SCRIPT), str(NODE_MODULES), "compare", str(path), str(out), str(request), "--normalize-keys"],
        capture_output=True,
        text=True,
    )
    if three.returncode != 0:
        return {"file": path.name, "error": three.stderr.strip()[-300:]}
    cmp = json.loads(three.stdout)
    worst = max(cmp["animations"], key=lambda a: a["vertex"]["max_m"])["vertex"]
    return {
        "file": path.name,
        "reported_mm": rep["summary"]["max_position_error_mm"],
        "reported_weights": weights,
        "keys": f"{rep['keys_before']} -> {rep['keys_after']}",
        "bound": rep["summary"].get("bound"),
        "reported_vertex_mm": rep["summary"].get("max_vertex_error_mm"),
        "three_vertex_mm": cmp["vertex_max_m"] * 1e3,
        "three_vertex_at": f"{worst['mesh']} v{worst['vertex']} t={worst['time']:.4g}s" if worst["mesh"] else "-",
        "three_joint_mm": cmp["joint_max_m"] * 1e3,
        "three_node_mm": cmp["node_max_m"] * 1e3,
        "numpy_vertex_mm": numpy_vertex_error(path, out, times) * 1e3,
        "samples": sum(a["samples"] for a in cmp["animations"]),
        "animation_bytes": anim_bytes,
        "seconds": rep["wall_seconds"],
    }


def run_usd(path: Path, out_dir: Path, max_error: str, bound: str = "mesh") -> list[dict]:
    """One row per SkelAnimation: kfusd's reported error and the worst vertex of its skinned meshes, with
    ``--bound bound``."""
    from kfusd.io.usd import UsdDocument
    from kfusd.io.usd_mesh import read_stage_meshes
    from kfusd.mesh import vertex_error

    out = out_dir / f"{path.stem}.{bound}{path.suffix}"
    report = out_dir / f"{path.stem}.{bound}.report.json"
    cmd = [sys.executable, "-m", "kfusd", "compress", str(path), "-o", str(out), "--max-error", max_error]
    cmd += ["--bound", bound]
    proc = subprocess.run(cmd + ["--report", str(report), "-q"], capture_output=True, text=True)
    if proc.returncode != 0:
        return [{"file": path.name, "error": proc.stderr.strip()[-300:]}]
    rep = {a["name"]: a for a in json.loads(report.read_text())["animations"]}
    original, reduced = UsdDocument.open(path), UsdDocument.open(out)
    meshes, _ = read_stage_meshes(original.stage)
    rows = []
    for clip in original.animations.clips:
        other = next(c for c in reduced.animations.clips if c.name == clip.name)
        keys = clip.sample_times()
        times = np.unique(np.concatenate([keys, (keys[1:] + keys[:-1]) / 2]))
        worst = vertex_error(meshes[clip.name], clip, other, times)
        a = rep[clip.name]
        rows.append(
            {
                "file": f"{path.name} {'/'.join(clip.name.rsplit('/', 2)[-2:])}",
                "bound": a.get("bound", bound),
                "keys": f"{a['keys_before']} -> {a['keys_after']}",
                "reported_mm": (a["error"].get("position_mm") or {}).get("max") or 0.0,
                "vertex_mm": worst.max_m * 1e3,
                "vertex_at": f"{worst.mesh.rsplit('/', 1)[-1]} v{worst.vertex} t={worst.time:.4g}s"
                if worst.mesh
                else "-",
            }
        )
    return rows


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--max-error", default="1mm")
    parser.add_argument("--json", type=Path, help="also write the rows as JSON")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="kfusd-vertex-") as tmp:
        tmp_dir = Path(tmp)
        files = [CORPUS / "gltf" / f for f in CORPUS_FILES]
        files.append(scaled_cesium_man(CORPUS / "gltf" / "CesiumMan.glb", tmp_dir / "CesiumMan_Armature001.glb"))
        files.append(rigid_scaled_scene(tmp_dir / "RigidInches.glb"))
        rows = []
        for f in files:
            out_dir = tmp_dir / f.stem
            out_dir.mkdir(exist_ok=True)
            rows.append(run(f, out_dir, args.max_error))
            if "error" not in rows[-1]:
                rows[-1]["joints_bound"] = run(f, out_dir, args.max_error, "joints")
            print(json.dumps(rows[-1]), file=sys.stderr)
        usd_rows = []
        for name in USD_FILES:
            out_dir = tmp_dir / ("usd-" + Path(name).stem)
            out_dir.mkdir(exist_ok=True)
            for bound in ("joints", "mesh"):
                usd_rows += run_usd(CORPUS / "usd" / name, out_dir, args.max_error, bound)
            print(json.dumps(usd_rows[-1]), file=sys.stderr)
    head = "| file | keys | kfusd reports | three.js: worst vertex | at | three.js: worst joint (node) "
    head += "| numpy: worst vertex |"
    print(head)
    print("|" + "---|" * 7)
    for r in rows:
        if "error" in r:
            print(f"| {r['file']} | failed: {r['error']} |||||")
            continue
        rep = f"{r['reported_mm']:.3f} mm" + (f", weight {r['reported_weights']:.4g}" if r["reported_weights"] else "")
        print(
            f"| {r['file']} | {r['keys']} | {rep} | {r['three_vertex_mm']:.3f} mm | {r['three_vertex_at']} "
            f"| {r['three_joint_mm']:.3f} mm ({r['three_node_mm']:.3f} mm) | {r['numpy_vertex_mm']:.3f} mm |"
        )
    print()
    print(
        "| file | keys before | `--bound joints`: keys, animation bytes, seconds, three.js vertex "
        "| mesh-aware default: keys, animation bytes, seconds, three.js vertex |"
    )
    print("|" + "---|" * 4)
    for r in rows:
        if "joints_bound" not in r or "error" in r["joints_bound"]:
            continue
        j = r["joints_bound"]
        print(
            f"| {r['file']} | {r['keys'].split(' -> ')[0]} | {j['keys'].split(' -> ')[1]}, {j['animation_bytes']} B, "
            f"{j['seconds']:.2f} s, {j['three_vertex_mm']:.3f} mm | {r['keys'].split(' -> ')[1]}, "
            f"{r['animation_bytes']} B, {r['seconds']:.2f} s, {r['three_vertex_mm']:.3f} mm |"
        )
    print()
    print("| USD file, clip | bound | keys | kfusd reports | UsdSkel (kfusd.mesh): worst vertex | at |")
    print("|" + "---|" * 6)
    for r in usd_rows:
        if "error" in r:
            print(f"| {r['file']} | failed: {r['error']} ||||")
            continue
        print(
            f"| {r['file']} | {r['bound']} | {r['keys']} | {r['reported_mm']:.3f} mm | {r['vertex_mm']:.3f} mm "
            f"| {r['vertex_at']} |"
        )
    if args.json:
        args.json.write_text(json.dumps({"gltf": rows, "usd": usd_rows}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
