"""EXT_meshopt_compression through the PyPI ``meshopt`` binding: byte-exact round trips against three.js's own
MeshoptDecoder, and the checks on compressed bufferViews a file may lie about."""

from __future__ import annotations

import base64
import json
import subprocess
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("meshopt", reason="the web extra (pip install 'kfusd[web]') is not installed")

from kfusd.io import meshopt as km  # noqa: E402
from kfusd.io.gltf_accessors import MESHOPT  # noqa: E402

HERE = Path(__file__).resolve().parent
DECODE = HERE / "node" / "meshopt_decode.mjs"


def three_decode(node_modules: Path, jobs: list[dict], tmp: Path) -> list[dict]:
    path = tmp / "jobs.json"
    path.write_text(json.dumps(jobs))
    out = subprocess.run(["node", str(DECODE), str(node_modules), str(path)], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout)


def _unit(rng: np.random.Generator, n: int, k: int) -> np.ndarray:
    v = rng.normal(size=(n, k))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def _cases() -> list[tuple[str, np.ndarray]]:
    """(filter, filtered rows) for each filter, on smooth and random data."""
    rng = np.random.default_rng(18)
    t = np.linspace(0, 4, 301)[:, None]
    smooth_q = np.concatenate([np.sin(t) * 0.3, np.cos(t * 0.7) * 0.2, np.sin(t * 0.2) * 0.1, np.ones_like(t)], 1)
    smooth_q /= np.linalg.norm(smooth_q, axis=1, keepdims=True)
    oct_in = np.concatenate([_unit(rng, 97, 3), np.sign(rng.normal(size=(97, 1)))], 1)
    plain = rng.integers(0, 256, size=(77, 12), dtype=np.uint8)
    times = np.arange(301, dtype=np.float32).view(np.uint8).reshape(301, 4)
    mo = km.require()
    return [
        ("NONE", plain),
        ("NONE", times),
        ("QUATERNION", km.quaternion_rows(smooth_q, 12)),
        ("QUATERNION", km.quaternion_rows(_unit(rng, 64, 4), 16)),
        ("EXPONENTIAL", km.exponential_rows(np.sin(t * np.arange(1, 4)) * 40.0, 16, "Separate")),
        ("EXPONENTIAL", km.exponential_rows(rng.normal(size=(50, 3)), 10, "SharedVector")),
        ("OCTAHEDRAL", np.asarray(mo.encode_filter_oct(oct_in.astype(np.float32), 8, 12), dtype=np.uint8)),
        ("OCTAHEDRAL", np.asarray(mo.encode_filter_oct(oct_in.astype(np.float32), 4, 8), dtype=np.uint8)),
    ]


@pytest.mark.node
def test_python_and_three_decode_the_same_bytes(node_modules: Path, tmp_path: Path) -> None:
    cases = _cases()
    jobs, expected = [], []
    for filt, rows in cases:
        data = km.encode_rows(rows)
        count, stride = rows.shape
        jobs.append({"data": km.to_base64(data), "count": count, "size": stride, "mode": "ATTRIBUTES", "filter": filt})
        doc = {
            "bufferViews": [
                {
                    "buffer": 1,
                    "byteLength": count * stride,
                    "extensions": {MESHOPT: km.extension_for(0, 0, len(data), count, stride, filt)},
                }
            ]
        }
        decoded = km.decode_view(doc, [data, None], 0)
        assert decoded == km.decode_rows(rows, filt).tobytes()
        if filt == "NONE":
            assert decoded == rows.tobytes()  # lossless without a filter
        expected.append(decoded)
    got = three_decode(node_modules, jobs, tmp_path)
    for (filt, rows), want, res in zip(cases, expected, got, strict=True):
        assert "error" not in res, (filt, res)
        played = base64.b64decode(res["data"])
        if filt != "OCTAHEDRAL":
            assert played == want, filt  # the filters kfusd writes for animation: byte for byte
            continue
        # the octahedral filter (normals, not animation) rounds differently in the native and the wasm build:
        # seen here, 1 of 388 components of the 8-bit case one step apart; never more than one step
        dtype = np.int16 if rows.shape[1] == 8 else np.int8
        a = np.frombuffer(played, dtype).astype(int)
        b = np.frombuffer(want, dtype).astype(int)
        assert np.abs(a - b).max() <= 1


def test_quaternion_filter_stays_within_its_bits() -> None:
    q = _unit(np.random.default_rng(3), 500, 4)
    for bits in (8, 12, 16):
        got = km.decode_rows(km.quaternion_rows(q, bits), "QUATERNION").view(np.int16).astype(np.float64) / 32767.0
        err = np.minimum(np.abs(got - q).max(axis=1), np.abs(got + q).max(axis=1)).max()
        assert err < 1.0 / (1 << (bits - 1)), bits  # three components in +-1/sqrt(2) at bits, the fourth derived


def _doc(data: bytes, count: int, stride: int, **ext) -> dict:
    e = km.extension_for(0, 0, len(data), count, stride, "NONE") | ext
    return {"bufferViews": [{"buffer": 1, "byteLength": count * stride, "extensions": {MESHOPT: e}}]}


def test_bad_compressed_data_is_a_one_line_error() -> None:
    rows = np.random.default_rng(1).integers(0, 256, size=(40, 8), dtype=np.uint8)
    data = km.encode_rows(rows)
    cases = {
        "truncated": (_doc(data, 40, 8), [data[: len(data) // 2], None]),
        "wrong filter name": (_doc(data, 40, 8, filter="ZSTD"), [data, None]),
        "filter does not fit the stride": (_doc(data, 40, 8, filter="EXPONENTIAL", byteStride=6), [data, None]),
        "quaternion filter on 12-byte rows": (_doc(data, 40, 12, filter="QUATERNION"), [data + b"\0" * 80, None]),
        "byteLength past the buffer": (_doc(data, 40, 8, byteLength=len(data) + 100), [data, None]),
        "byteLength too short": (_doc(data, 40, 8, byteLength=len(data) - 9), [data, None]),
        "unknown mode": (_doc(data, 40, 8, mode="POINTS"), [data, None]),
        "no data in the buffer": (_doc(data, 40, 8), [None, None]),
    }
    lying = _doc(data, 40, 8)
    lying["bufferViews"][0]["byteLength"] = 40 * 8 + 4
    cases["bufferView byteLength lies"] = (lying, [data, None])
    for name, (doc, buffers) in cases.items():
        with pytest.raises(km.MeshoptError) as info:
            km.decode_view(doc, buffers, 0)
        message = str(info.value)
        assert "\n" not in message and "bufferView 0" in message, (name, message)
