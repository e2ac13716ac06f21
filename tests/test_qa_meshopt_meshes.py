"""QA: thinning a gltfpack -c output bounds its (meshopt-compressed) mesh vertices (docs/qa.md, D8).

gltfpack -c compresses the meshes and the skin's inverse bind matrices with EXT_meshopt_compression. kfusd read
the animation of such files but not the meshes, fell back to the joints and their virtual points 10 cm away and
said "no mesh follows it": on RiggedSimple (4.8 m across) three.js then showed 4.10 mm between the gltfpack file
and kfusd's output at the 1 mm default bound (reported 0.09 mm). Decoding the compressed views in
kfusd/io/gltf_mesh.py with kfusd.io.meshopt.read_accessor_raw (as the animation reader does) fixes it here
(0.845 mm), but then the byte estimate of kfusd/compress.py (``stored_sizes``/``_stored``, which reads accessors
with ``[blob]`` as the only buffer) raises IndexError on gltfpack's two-buffer files (CesiumMan -c): both must
land together.
"""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import pytest

import kfusd

HERE = Path(__file__).resolve().parent


@pytest.fixture(scope="module")
def packed(tmp_path_factory: pytest.TempPathFactory, corpus: Path, node_modules: Path) -> Path:
    pytest.importorskip("meshopt")
    src = corpus / "gltf" / "RiggedSimple.glb"
    out = tmp_path_factory.mktemp("qa_packed") / "RiggedSimple.c.glb"
    subprocess.run(
        [str(node_modules / ".bin" / "gltfpack"), "-i", str(src), "-o", str(out), "-c", "-af", "0"],
        capture_output=True,
        check=True,
    )
    return out


@pytest.mark.corpus
@pytest.mark.node
def test_gltfpack_output_is_bounded_on_its_vertices_as_three_js_plays_it(packed: Path, node_modules: Path) -> None:
    out = packed.with_name("RiggedSimple.c.kf.glb")
    report = kfusd.compress_asset(packed, out, report=False)
    summary = report.data["summary"]
    assert summary["bound"] == "mesh", report.data["warnings"]
    proc = subprocess.run(
        ["node", str(HERE / "node" / "three_vertices.mjs"), str(node_modules), "compare", str(packed), str(out)],
        capture_output=True,
        text=True,
        check=True,
    )
    shown = json.loads(proc.stdout)["vertex_max_m"]
    assert shown <= 1e-3 and shown <= summary["max_vertex_error_mm"] * 1e-3 * 1.05 + 1e-9, shown


@pytest.mark.corpus
@pytest.mark.node
def test_a_gltfpack_file_with_a_fallback_buffer_is_thinned_on_its_vertices(
    tmp_path: Path, corpus: Path, node_modules: Path
) -> None:
    """gltfpack -c -cf writes a second (fallback) buffer: the stored-size estimate of the shared time sets read the
    written accessors with the main buffer alone and raised IndexError once the meshes were read."""
    pytest.importorskip("meshopt")
    src = tmp_path / "CesiumMan.c.glb"
    subprocess.run(
        [str(node_modules / ".bin" / "gltfpack"), "-i", str(corpus / "gltf" / "CesiumMan.glb"), "-o", str(src)]
        + ["-c", "-cf"],
        capture_output=True,
        check=True,
    )
    assert len(json.loads(src.read_bytes()[20 : 20 + int.from_bytes(src.read_bytes()[12:16], "little")])["buffers"]) > 1
    report = kfusd.compress_asset(src, tmp_path / "out.glb", report=False)
    assert report.data["summary"]["bound"] == "mesh", report.data["warnings"]
