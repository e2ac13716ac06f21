"""Issue 18, the meshopt stream layout (:mod:`kfusd.io.meshopt_layout`): each compressed stream costs ~33 bytes
besides its data, so a stream compressing does not make smaller is stored plain (its decoded bytes) and streams
of one filter are grouped where that is fewer bytes; what a client decodes stays the same bytes, and on a small
real file (RiggedFigure) ``--meshopt`` is no larger than the default output, validates and plays within the
bound in three.js."""

from __future__ import annotations

import json
import struct
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("meshopt", reason="the web extra (pip install 'kfusd[web]') is not installed")

from test_web import three_error_m, validate, write_web  # noqa: E402

from kfusd.io import meshopt  # noqa: E402
from kfusd.io import meshopt_layout as ml  # noqa: E402
from kfusd.io.gltf import GltfDocument  # noqa: E402
from kfusd.io.gltf_accessors import MESHOPT, animation_bytes  # noqa: E402


class Blob:
    """The writer's output buffer: 4-byte aligned parts, their offsets."""

    def __init__(self) -> None:
        self.data = b""

    def add(self, data: bytes) -> int:
        self.data += b"\0" * (-len(self.data) % 4)
        start = len(self.data)
        self.data += data
        return start


def decoded(views: list[dict], blob: Blob, part: dict, nbytes: int) -> bytes:
    """The ``nbytes`` a client reads for ``part`` (its bufferView decoded where compressed)."""
    view = views[part["bufferView"]]
    ext = (view.get("extensions") or {}).get(MESHOPT)
    if ext is None:
        start = view["byteOffset"] + part["byteOffset"]
        return blob.data[start : start + nbytes]
    import meshopt as mo

    data = blob.data[ext["byteOffset"] : ext["byteOffset"] + ext["byteLength"]]
    out = mo.decode_gltf_buffer(data, ext["count"], ext["byteStride"], "ATTRIBUTES", ext.get("filter"))
    raw = np.ascontiguousarray(out).view(np.uint8).tobytes()
    return raw[part["byteOffset"] : part["byteOffset"] + nbytes]


def layout(streams: dict) -> tuple[list[dict], Blob]:
    blob = Blob()
    return ml.compress_streams(streams, blob.add, 0), blob


def smooth_quaternions(n: int) -> np.ndarray:
    a = np.linspace(0, 1.5, n)
    q = np.stack([np.sin(a / 2) * 0.6, np.sin(a / 2) * 0.8, np.zeros(n), np.cos(a / 2)], -1)
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def test_tiny_streams_are_stored_plain_as_a_client_decodes_them() -> None:
    """Two times and eight quaternion keys: compressed they would cost 47 + 100 bytes (RiggedFigure before), plain
    8 + 64; the plain view holds exactly the bytes the filters decode to, and nothing is declared compressed."""
    times = np.array([[0.0], [1.0]], dtype=np.float32)
    time_rows = meshopt.exponential_rows(times, 16)
    quat_rows = meshopt.quaternion_rows(smooth_quaternions(8), 12)
    t_part, q_part = {}, {}
    streams = {(4, "EXPONENTIAL"): [(t_part, time_rows)], (8, "QUATERNION"): [(q_part, quat_rows)]}
    views, blob = layout(streams)
    assert len(views) == 1 and MESHOPT not in (views[0].get("extensions") or {})
    assert views[0]["byteLength"] == 8 + 64
    assert decoded(views, blob, t_part, 8) == meshopt.decode_rows(time_rows, "EXPONENTIAL").tobytes()
    assert decoded(views, blob, q_part, 64) == meshopt.decode_rows(quat_rows, "QUATERNION").tobytes()
    doc: dict = {}
    ml.add_placeholder(doc, views)
    assert doc == {}  # no placeholder buffer, no extension required


def test_streams_of_one_filter_are_grouped_and_decode_to_the_same_bytes() -> None:
    """Key times (stride 4) and translations (stride 12) through the EXPONENTIAL filter, small: one compressed
    stream is fewer bytes than two; each part decodes to its own filter output. A long quaternion stream stays
    compressed on its own."""
    rng = np.random.default_rng(0)
    times = np.arange(20, dtype=np.float32).reshape(-1, 1) / 30
    moves = np.cumsum(rng.normal(0, 0.01, (20, 3)), axis=0).astype(np.float32)
    t_rows, m_rows = meshopt.exponential_rows(times, 14), meshopt.exponential_rows(moves, 12, "SharedComponent")
    q_rows = meshopt.quaternion_rows(smooth_quaternions(2000), 12)
    t_part, m_part, q_part = {}, {}, {}
    streams = {
        (4, "EXPONENTIAL"): [(t_part, t_rows)],
        (12, "EXPONENTIAL"): [(m_part, m_rows)],
        (8, "QUATERNION"): [(q_part, q_rows)],
    }
    separate = sum(len(meshopt.encode_rows(r)) for r in (t_rows, m_rows, q_rows))
    views, blob = layout(streams)
    filters = sorted((v["extensions"][MESHOPT].get("filter"), v["extensions"][MESHOPT]["byteStride"]) for v in views)
    assert filters == [("EXPONENTIAL", 4), ("QUATERNION", 8)] or filters == [("EXPONENTIAL", 12), ("QUATERNION", 8)]
    assert sum(v["extensions"][MESHOPT]["byteLength"] for v in views) < separate
    assert decoded(views, blob, t_part, t_rows.nbytes) == meshopt.decode_rows(t_rows, "EXPONENTIAL").tobytes()
    assert decoded(views, blob, m_part, m_rows.nbytes) == meshopt.decode_rows(m_rows, "EXPONENTIAL").tobytes()
    assert decoded(views, blob, q_part, q_rows.nbytes) == meshopt.decode_rows(q_rows, "QUATERNION").tobytes()


def test_small_file_meshopt_is_no_larger_than_the_default_and_plays_within_the_bound(
    corpus: Path, node_modules: Path, tmp_path: Path
) -> None:
    """RiggedFigure: ``--meshopt`` wrote 147 animation bytes (two compressed streams) against the default's 72;
    now no more than the default, 0 validator errors, three.js within 1 mm at every key time and midpoint."""
    src = corpus / "gltf" / "RiggedFigure.glb"
    sizes = {}
    for name, web in {"default": {}, "meshopt": {"meshopt": True}}.items():
        dest = tmp_path / f"{name}.glb"
        write_web(src, dest, **web)
        data = dest.read_bytes()
        sizes[name] = animation_bytes(json.loads(data[20 : 20 + struct.unpack_from("<I", data, 12)[0]]))
    out = tmp_path / "meshopt.glb"
    assert sizes["meshopt"] <= sizes["default"], sizes
    assert validate(node_modules, out)["numErrors"] == 0
    assert three_error_m(node_modules, GltfDocument.open(src), out, tmp_path) <= 1e-3 + 1e-6
