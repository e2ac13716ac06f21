"""Bad input, built by each test itself, through the real command line (``kfusd compress`` in a subprocess).

Every case must give exit code 2, exactly one line ``kfusd: error: <file>: <problem>`` on stderr (no traceback),
no output file, no report, no temporary file left behind, and the input byte-identical (the whole folder is
hashed before and after). Cases a reader accepts on purpose (non-unit glTF quaternions, a USD without
SkelAnimation) assert what the code documents instead.
"""

from __future__ import annotations

import http.server
import json
import math
import re
import struct
import threading
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from builders.cli import kfusd_in_process
from robustness_helpers import (
    MEMORY_LIMIT_BYTES,
    Batch,
    _usd_character,
    assert_one_line_error,
    audit_events,
    bvh_text,
    glb_bytes,
    kfusd,
    reducer_available,
    refused,
    small_gltf_doc,
    tree,
    write_gltf,
)

needs_reducer = pytest.mark.skipif(not reducer_available(), reason="kfusd.reduce.reduce_bounded not written yet")


# --------------------------------------------------------------------------------------------- glTF

GltfCase = Callable[[Path], tuple[str, tuple[str, ...]]]


def _glb(folder: Path, doc: dict, blob: bytes, name: str = "bad.glb") -> str:
    (folder / name).write_bytes(glb_bytes(doc, blob))
    return name


def _case_truncated_glb(folder: Path) -> tuple[str, tuple[str, ...]]:
    doc, blob = small_gltf_doc()
    data = glb_bytes(doc, blob)
    (folder / "bad.glb").write_bytes(data[: len(data) * 2 // 3])
    return "bad.glb", ("truncated",)


def _case_truncated_glb_header(folder: Path) -> tuple[str, tuple[str, ...]]:
    doc, blob = small_gltf_doc()
    (folder / "bad.glb").write_bytes(glb_bytes(doc, blob)[:10])
    return "bad.glb", ("12-byte header",)


def _case_wrong_magic(folder: Path) -> tuple[str, tuple[str, ...]]:
    doc, blob = small_gltf_doc()
    (folder / "bad.glb").write_bytes(b"gltf" + glb_bytes(doc, blob)[4:])
    return "bad.glb", ("not a GLB file", "magic")


def _case_invalid_json_gltf(folder: Path) -> tuple[str, tuple[str, ...]]:
    doc, blob = small_gltf_doc()
    write_gltf(folder / "bad.gltf", doc, blob)
    text = (folder / "bad.gltf").read_text()
    (folder / "bad.gltf").write_text(text[: len(text) // 2])
    return "bad.gltf", ("invalid glTF JSON",)


def _case_invalid_json_glb(folder: Path) -> tuple[str, tuple[str, ...]]:
    doc, blob = small_gltf_doc()
    data = bytearray(glb_bytes(doc, blob))
    data[20] = ord("[")  # the JSON chunk's opening brace becomes a bracket: '[' "asset": ... is not JSON
    (folder / "bad.glb").write_bytes(bytes(data))
    return "bad.glb", ("invalid glTF JSON",)


def _case_nan_literal_json(folder: Path) -> tuple[str, tuple[str, ...]]:
    doc, blob = small_gltf_doc()
    write_gltf(folder / "bad.gltf", doc, blob)
    text = (folder / "bad.gltf").read_text().replace('"translation": [\n    0.0', '"translation": [\n    NaN', 1)
    assert "NaN" in text
    (folder / "bad.gltf").write_text(text)
    return "bad.gltf", ("NaN",)


def _case_accessor_index_out_of_range(folder: Path) -> tuple[str, tuple[str, ...]]:
    doc, blob = small_gltf_doc()
    doc["animations"][0]["samplers"][0]["output"] = 99
    return _glb(folder, doc, blob), ("accessor", "99", "out of range")


def _case_accessor_index_negative(folder: Path) -> tuple[str, tuple[str, ...]]:
    doc, blob = small_gltf_doc()
    doc["animations"][0]["samplers"][1]["input"] = -1
    return _glb(folder, doc, blob), ("accessor", "-1", "out of range")


def _case_buffer_view_index_out_of_range(folder: Path) -> tuple[str, tuple[str, ...]]:
    doc, blob = small_gltf_doc()
    doc["accessors"][1]["bufferView"] = 7
    return _glb(folder, doc, blob), ("bufferView", "7", "out of range")


def _case_buffer_view_past_buffer(folder: Path) -> tuple[str, tuple[str, ...]]:
    doc, blob = small_gltf_doc()
    doc["bufferViews"][2]["byteOffset"] = len(blob) - 4
    return _glb(folder, doc, blob), ("bufferView 2", "outside buffer 0")


def _case_counts_differ(folder: Path) -> tuple[str, tuple[str, ...]]:
    doc, blob = small_gltf_doc()
    doc["accessors"][2]["count"] -= 1  # 7 translations for 8 times
    return _glb(folder, doc, blob), ("sampler 1", "output has 7 elements", "8 keys")


def _case_times_not_increasing(folder: Path) -> tuple[str, tuple[str, ...]]:
    doc, blob = small_gltf_doc()
    times = np.frombuffer(bytes(blob[:32]), "<f4").copy()
    times[[3, 4]] = times[[4, 3]]
    blob[:32] = times.tobytes()
    return _glb(folder, doc, blob), ("not strictly increasing",)


def _case_times_repeated(folder: Path) -> tuple[str, tuple[str, ...]]:
    doc, blob = small_gltf_doc()
    times = np.frombuffer(bytes(blob[:32]), "<f4").copy()
    times[5] = times[4]
    blob[:32] = times.tobytes()
    return _glb(folder, doc, blob), ("not strictly increasing",)


def _float_at(blob: bytearray, view: dict, index: int, value: float) -> None:
    struct.pack_into("<f", blob, view["byteOffset"] + 4 * index, value)


def _case_nan_time(folder: Path) -> tuple[str, tuple[str, ...]]:
    doc, blob = small_gltf_doc()
    _float_at(blob, doc["bufferViews"][0], 2, math.nan)
    return _glb(folder, doc, blob), ("key times are not finite",)


def _case_nan_value(folder: Path) -> tuple[str, tuple[str, ...]]:
    doc, blob = small_gltf_doc()
    _float_at(blob, doc["bufferViews"][2], 4, math.nan)
    return _glb(folder, doc, blob), ("sampler 1", "not finite")


def _case_inf_value(folder: Path) -> tuple[str, tuple[str, ...]]:
    doc, blob = small_gltf_doc()
    _float_at(blob, doc["bufferViews"][1], 9, -math.inf)
    return _glb(folder, doc, blob), ("sampler 0", "not finite")


def _case_inf_time(folder: Path) -> tuple[str, tuple[str, ...]]:
    doc, blob = small_gltf_doc()
    _float_at(blob, doc["bufferViews"][0], 7, math.inf)
    return _glb(folder, doc, blob), ("key times are not finite",)


def _case_zero_quaternion(folder: Path) -> tuple[str, tuple[str, ...]]:
    doc, blob = small_gltf_doc()
    for c in range(4):
        _float_at(blob, doc["bufferViews"][1], 4 * 3 + c, 0.0)
    return _glb(folder, doc, blob), ("rotation key 3", "zero quaternion")


def _case_missing_bin(folder: Path) -> tuple[str, tuple[str, ...]]:
    doc, blob = small_gltf_doc()
    write_gltf(folder / "bad.gltf", doc, blob)
    (folder / "bad.bin").unlink()
    return "bad.gltf", ("bad.bin", "not found")


def _case_short_bin(folder: Path) -> tuple[str, tuple[str, ...]]:
    doc, blob = small_gltf_doc()
    write_gltf(folder / "bad.gltf", doc, blob)
    (folder / "bad.bin").write_bytes(bytes(blob[:-8]))
    return "bad.gltf", ("byteLength", "bytes are present")


GLTF_CASES: dict[str, GltfCase] = {
    "truncated GLB": _case_truncated_glb,
    "GLB shorter than its header": _case_truncated_glb_header,
    "wrong magic": _case_wrong_magic,
    "invalid JSON (.gltf)": _case_invalid_json_gltf,
    "invalid JSON (GLB chunk)": _case_invalid_json_glb,
    "NaN literal in JSON": _case_nan_literal_json,
    "accessor index out of range": _case_accessor_index_out_of_range,
    "negative accessor index": _case_accessor_index_negative,
    "bufferView index out of range": _case_buffer_view_index_out_of_range,
    "bufferView past its buffer": _case_buffer_view_past_buffer,
    "input and output counts differ": _case_counts_differ,
    "times not increasing": _case_times_not_increasing,
    "times repeated": _case_times_repeated,
    "NaN time": _case_nan_time,
    "Inf time": _case_inf_time,
    "NaN value": _case_nan_value,
    "Inf value": _case_inf_value,
    "zero-length quaternion": _case_zero_quaternion,
    "missing .bin": _case_missing_bin,
    "short .bin": _case_short_bin,
}


@pytest.fixture(scope="module")
def gltf_batch(tmp_path_factory: pytest.TempPathFactory) -> Batch:
    batch = Batch(tmp_path_factory.mktemp("bad_gltf"))
    for case, build in GLTF_CASES.items():
        batch.add(case, build)
    return batch.run()


@pytest.mark.parametrize("case", list(GLTF_CASES))
def test_bad_gltf_is_refused_in_one_line(gltf_batch: Batch, case: str) -> None:
    gltf_batch.check(case)


def test_bad_gltf_batch_prints_nothing_but_the_errors(gltf_batch: Batch) -> None:
    gltf_batch.check_stderr_is_only_these_errors()


def test_one_bad_gltf_alone_exits_2_with_one_line(tmp_path: Path) -> None:
    name, needles = _case_times_not_increasing(tmp_path)
    refused(tmp_path, name, *needles)


def test_debug_shows_the_traceback_and_still_writes_nothing(tmp_path: Path) -> None:
    name, _ = _case_counts_differ(tmp_path)
    before = tree(tmp_path)
    proc = kfusd("--debug", "compress", name, cwd=tmp_path)
    assert proc.returncode == 2
    assert "Traceback" in proc.stderr and "InputError" in proc.stderr
    assert proc.stderr.rstrip().splitlines()[-1].startswith(f"kfusd: error: {name}: ")
    assert tree(tmp_path) == before


def test_non_unit_quaternions_are_normalized_with_a_note(tmp_path: Path) -> None:
    """Documented in kfusd.io.gltf_read: float rotation keys off unit length by more than 1e-5 are normalized
    and a note says so (players normalize too); the reader does not refuse them."""
    from kfusd.io.gltf import GltfDocument

    doc, blob = small_gltf_doc()
    view = doc["bufferViews"][1]
    rot = np.frombuffer(bytes(blob[view["byteOffset"] : view["byteOffset"] + view["byteLength"]]), "<f4").copy()
    rot = rot.reshape(-1, 4) * np.linspace(0.5, 3.0, len(rot) // 4)[:, None].astype("<f4")
    blob[view["byteOffset"] : view["byteOffset"] + view["byteLength"]] = rot.astype("<f4").tobytes()
    path = tmp_path / "scaled.glb"
    path.write_bytes(glb_bytes(doc, blob))
    before = path.read_bytes()
    opened = GltfDocument.open(path)
    assert any("not unit length" in n and "normalized" in n for n in opened.animations.notes)
    track = next(t for t in opened.animations.clips[0].tracks if t.kind.value == "rotation")
    np.testing.assert_allclose(np.linalg.norm(track.values, axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(track.values, rot / np.linalg.norm(rot, axis=1, keepdims=True), atol=1e-7)
    assert path.read_bytes() == before


@needs_reducer
def test_non_unit_quaternions_compress_with_the_note_in_the_report(tmp_path: Path) -> None:
    doc, blob = small_gltf_doc()
    view = doc["bufferViews"][1]
    start, end = view["byteOffset"], view["byteOffset"] + view["byteLength"]
    blob[start:end] = (np.frombuffer(bytes(blob[start:end]), "<f4") * np.float32(2.0)).tobytes()
    (tmp_path / "scaled.glb").write_bytes(glb_bytes(doc, blob))
    proc = kfusd_in_process("compress", "scaled.glb", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert "rotation keys not unit length" in proc.stderr and "normalized" in proc.stderr, proc.stderr
    report = json.loads((tmp_path / "scaled.kf.report.json").read_text())
    assert any("not unit length" in w["message"] for w in report["warnings"]), report["warnings"]


# ---- accessors claiming far more data than the file holds: refused before anything is allocated


def _huge(how: str) -> Callable[[Path], tuple[str, tuple[str, ...]]]:
    def build(folder: Path) -> tuple[str, tuple[str, ...]]:
        doc, blob = small_gltf_doc()
        if how == "input count":
            doc["accessors"][0]["count"] = 2**31
        elif how == "output count":
            doc["accessors"][2]["count"] = 2**31
        elif how == "every count":
            for acc in doc["accessors"]:
                acc["count"] = 2**31
        elif how == "no bufferView":  # all zeros (the spec allows it): the reader would have to make them
            del doc["accessors"][0]["bufferView"]
            doc["accessors"][0]["count"] = 2**31
        elif how == "sparse count":
            doc["accessors"][2]["sparse"] = {
                "count": 2**31,
                "indices": {"bufferView": 0, "componentType": 5125},
                "values": {"bufferView": 2},
            }
        elif how == "buffer byteLength":
            doc["buffers"] = [{"byteLength": 2**40}]
        elif how == "bufferView byteLength":
            doc["bufferViews"][1]["byteLength"] = 2**40
            doc["accessors"][1]["count"] = 2**36
        return _glb(folder, doc, blob, "huge.glb"), ()

    return build


HUGE_CASES = [
    "input count",
    "output count",
    "every count",
    "no bufferView",
    "sparse count",
    "buffer byteLength",
    "bufferView byteLength",
]


@pytest.fixture(scope="module")
def huge_batch(tmp_path_factory: pytest.TempPathFactory) -> Batch:
    """Run under RLIMIT_AS = 1 GiB: allocating any of the claimed arrays (>= 8 GiB) would fail with MemoryError
    (an internal error, exit 3) instead of the exit-2 refusal."""
    batch = Batch(tmp_path_factory.mktemp("huge_gltf"))
    for how in HUGE_CASES:
        batch.add(how, _huge(how))
    return batch.run(memory_limit=MEMORY_LIMIT_BYTES)


@pytest.mark.parametrize("how", HUGE_CASES)
def test_accessor_claiming_2_31_elements_is_refused_without_allocating(huge_batch: Batch, how: str) -> None:
    huge_batch.check(how)


def test_the_memory_limit_is_real(tmp_path: Path) -> None:
    """The control for the test above: under the same limit, a child that does allocate 2**31 float32 fails."""
    import subprocess
    import sys

    from robustness_helpers import _limit_memory

    proc = subprocess.run(
        [sys.executable, "-c", "import numpy; numpy.ones(2**31, numpy.float32)"],
        capture_output=True,
        text=True,
        preexec_fn=lambda: _limit_memory(MEMORY_LIMIT_BYTES),
    )
    assert proc.returncode != 0 and "MemoryError" in proc.stderr


# ---- buffer URIs: never read outside the asset's folder, never touch the network


class _CountingHandler(http.server.BaseHTTPRequestHandler):
    hits: list[str] = []

    def do_GET(self) -> None:  # noqa: N802 - http.server's name
        type(self).hits.append(self.path)
        self.send_response(200)
        self.end_headers()

    def log_message(self, *args: object) -> None:
        pass


URI_CASES = {
    "../../secret.bin": "points outside the asset's folder",
    "../secret.bin": "points outside the asset's folder",
    "%2E%2E/%2e%2e/secret.bin": "points outside the asset's folder",
    "..%2F..%2Fsecret.bin": "points outside the asset's folder",
    "sub/../../../secret.bin": "points outside the asset's folder",
    "..\\..\\secret.bin": "not a relative file name",
    "ABSOLUTE": "not a relative file name",
    "FILE_URI": "has a scheme",
    "file:secret.bin": "has a scheme",
    "C:\\secret.bin": "has a scheme",
    "//127.0.0.1/secret.bin": "not a relative file name",
    "SYMLINK": "resolves outside the asset's folder",
    "http://HOST/secret.bin": "has a scheme",
    "https://HOST/secret.bin": "has a scheme",
    "ftp://HOST/secret.bin": "has a scheme",
}


@pytest.fixture(scope="module")
def uri_batch(tmp_path_factory: pytest.TempPathFactory) -> tuple[Batch, Path, list[str]]:
    """Every case's folder is ``root/caseNN``; ``root/../secret.bin`` (two levels up from the .gltf... and one
    more for the absolute and symlink cases) is a real buffer that WOULD make each file valid. A live HTTP server
    stands behind the network URIs. Returns the batch, the audit log and the HTTP requests received."""
    base = tmp_path_factory.mktemp("uris")
    root = base / "assets"
    root.mkdir()
    doc, blob = small_gltf_doc()
    secret = base / "secret.bin"
    secret.write_bytes(bytes(blob))
    (root / "secret.bin").write_bytes(bytes(blob))  # ../secret.bin from a case folder: still outside it
    _CountingHandler.hits = []
    server = http.server.HTTPServer(("127.0.0.1", 0), _CountingHandler)
    host = f"127.0.0.1:{server.server_address[1]}"
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    batch = Batch(root)
    for uri, needle in URI_CASES.items():

        def build(folder: Path, uri: str = uri, needle: str = needle) -> tuple[str, tuple[str, ...]]:
            if uri == "SYMLINK":
                (folder / "link.bin").symlink_to(secret)
                uri = "link.bin"
            uri = {"ABSOLUTE": str(secret), "FILE_URI": secret.as_uri()}.get(uri, uri.replace("HOST", host))
            write_gltf(folder / "scene.gltf", doc, blob, uri=uri)
            return "scene.gltf", ("buffer 0", needle)

        batch.add(uri, build)
    log = base / "audit.log"
    try:
        batch.run(audit_log=log)
    finally:
        server.shutdown()
        server.server_close()
    return batch, log, list(_CountingHandler.hits)


@pytest.mark.parametrize("uri", list(URI_CASES))
def test_buffer_uri_leaving_the_folder_is_refused(uri_batch: tuple[Batch, Path, list[str]], uri: str) -> None:
    uri_batch[0].check(uri)


def test_no_file_outside_the_asset_folders_is_opened(uri_batch: tuple[Batch, Path, list[str]]) -> None:
    batch, log, _ = uri_batch
    opened, _ = audit_events(log)
    gltf_opened = [p for p in opened if p.endswith("scene.gltf")]
    assert len(gltf_opened) >= len(URI_CASES), "the audit hook did not see the glTF files being read"
    assert not any(Path(p).name in ("secret.bin", "link.bin") for p in opened), [p for p in opened if "bin" in p]


def test_no_socket_is_made_and_the_server_gets_no_request(uri_batch: tuple[Batch, Path, list[str]]) -> None:
    _, log, hits = uri_batch
    assert audit_events(log)[1] == []
    assert hits == []


def test_the_audit_hook_sees_sockets(tmp_path: Path) -> None:
    """The control for the test above: the same hook records a socket made in the child."""
    import subprocess
    import sys

    from robustness_helpers import _AUDITED_MAIN

    log = tmp_path / "audit.log"
    code = _AUDITED_MAIN.replace("from kfusd.cli import main", "import socket; socket.socket().close(); main = None")
    code = code.replace("sys.exit(main(sys.argv[1:]))", "")
    subprocess.run([sys.executable, "-c", code], env={"KFUSD_TEST_AUDIT_LOG": str(log)}, check=True)
    assert audit_events(log)[1], log.read_text()


def test_relative_uri_inside_the_folder_still_works(tmp_path: Path) -> None:
    """The control for the refusals above: a plain relative name (in a subfolder, percent-encoded) is read."""
    from kfusd.io.gltf import GltfDocument

    doc, blob = small_gltf_doc()
    (tmp_path / "data").mkdir()
    (tmp_path / "data" / "my scene.bin").write_bytes(bytes(blob))
    write_gltf(tmp_path / "scene.gltf", doc, blob, uri="data/my%20scene.bin")
    assert len(GltfDocument.open(tmp_path / "scene.gltf").animations.clips[0].tracks) == 2


# --------------------------------------------------------------------------------------------- USD


def _random_usdc(folder: Path) -> tuple[str, tuple[str, ...]]:
    rng = np.random.default_rng(8)
    (folder / "noise.usdc").write_bytes(b"PXR-USDC" + rng.bytes(4096))
    return "noise.usdc", ("USD cannot open it",)


def _damaged_usdc(folder: Path) -> tuple[str, tuple[str, ...]]:
    real = _usd_character(folder / "real.usdc").read_bytes()
    damaged = bytearray(real)
    damaged[88:] = np.random.default_rng(9).bytes(len(real) - 88)  # keep the bootstrap header (magic, toc offset)
    (folder / "real.usdc").unlink()
    (folder / "noise.usdc").write_bytes(bytes(damaged))
    return "noise.usdc", ("USD cannot open it",)


def _truncated_usdc(keep: float) -> Callable[[Path], tuple[str, tuple[str, ...]]]:
    def build(folder: Path) -> tuple[str, tuple[str, ...]]:
        real = _usd_character(folder / "full.usdc").read_bytes()
        (folder / "full.usdc").unlink()
        (folder / "cut.usdc").write_bytes(real[: int(len(real) * keep)])
        return "cut.usdc", ("USD cannot open it",)

    return build


def _garbage_usda(folder: Path) -> tuple[str, tuple[str, ...]]:
    (folder / "bad.usda").write_text('#usda 1.0\ndef SkelAnimation "Anim" {\n  quatf[] rotations.timeSamples = {\n')
    return "bad.usda", ("USD cannot open it",)


def _non_utf8_usda(folder: Path) -> tuple[str, tuple[str, ...]]:
    """USD quotes the undecodable bytes in its parse error; kfusd used to crash turning that error into text."""
    (folder / "latin1.usda").write_bytes(b'#usda 1.0\ndef Xform "Caf\xe9" {\n}\n')
    return "latin1.usda", ("USD cannot open it", "not UTF-8")


def _random_usdz(folder: Path) -> tuple[str, tuple[str, ...]]:
    (folder / "bad.usdz").write_bytes(b"PK\x03\x04" + np.random.default_rng(3).bytes(2000))
    return "bad.usdz", ("USD cannot open it",)


def _anim_edit(suffix: str, edit: Callable[[object], None], *needles: str) -> Callable[[Path], tuple]:
    def build(folder: Path) -> tuple[str, tuple[str, ...]]:
        from pxr import Usd, UsdSkel

        path = _usd_character(folder / f"char{suffix}")
        stage = Usd.Stage.Open(str(path))
        edit(UsdSkel.Animation(stage.GetPrimAtPath("/Char/Skel/Anim")))
        stage.GetRootLayer().Save()
        return path.name, ("/Char/Skel/Anim", *needles)

    return build


def _wrong_length_rotations(anim: object) -> None:
    from pxr import Vt

    anim.GetRotationsAttr().Set(Vt.QuatfArray.FromNumpy(np.tile(np.float32([0, 0, 0, 1]), (2, 1))), 5.0)


def _wrong_length_translations(anim: object) -> None:
    from pxr import Vt

    anim.GetTranslationsAttr().Set(Vt.Vec3fArray.FromNumpy(np.zeros((7, 3), np.float32)), 0.0)


def _wrong_length_scales(anim: object) -> None:
    from pxr import Vt

    anim.GetScalesAttr().Set(Vt.Vec3hArray.FromNumpy(np.ones((1, 3), np.float16)), 3.0)


def _more_joints_than_values(anim: object) -> None:
    anim.GetJointsAttr().Set(list(anim.GetJointsAttr().Get()) + ["j0/j1/j2/extra"])


def _nan_rotation(anim: object) -> None:
    from pxr import Vt

    q = np.tile(np.float32([0, 0, 0, 1]), (3, 1))
    q[1, 0] = np.nan
    anim.GetRotationsAttr().Set(Vt.QuatfArray.FromNumpy(q), 4.0)


def _inf_translation(anim: object) -> None:
    from pxr import Vt

    t = np.zeros((3, 3), np.float32)
    t[2, 1] = np.inf
    anim.GetTranslationsAttr().Set(Vt.Vec3fArray.FromNumpy(t), 6.0)


def _zero_quaternion(anim: object) -> None:
    from pxr import Vt

    q = np.tile(np.float32([0, 0, 0, 1]), (3, 1))
    q[2] = 0.0
    anim.GetRotationsAttr().Set(Vt.QuatfArray.FromNumpy(q), 7.0)


ANIM_EDITS = {
    "rotations shorter than joints": (_wrong_length_rotations, "rotations at time 5", "2 values for 3 joints"),
    "translations longer than joints": (_wrong_length_translations, "translations at time 0", "7 values for 3 joints"),
    "scales shorter than joints": (_wrong_length_scales, "scales", "1 values for 3 joints"),
    "joints longer than the arrays": (_more_joints_than_values, "values for 4 joints"),
    "NaN rotation": (_nan_rotation, "rotations at time 4", "NaN or infinite"),
    "Inf translation": (_inf_translation, "translations at time 6", "NaN or infinite"),
    "zero quaternion": (_zero_quaternion, "rotations at time 7", "zero-length quaternion"),
}


def _usda_metadata(key: str, value: str, *needles: str) -> Callable[[Path], tuple[str, tuple[str, ...]]]:
    """A valid character whose layer metadatum ``key`` (metersPerUnit, timeCodesPerSecond, framesPerSecond) is
    rewritten to ``value`` in the usda text."""

    def build(folder: Path) -> tuple[str, tuple[str, ...]]:
        path = _usd_character(folder / "units.usda")
        text, n = re.subn(rf"\b{key} = \S+", f"{key} = {value}", path.read_text(), count=1)
        assert n == 1, key
        path.write_text(text)
        return path.name, needles

    return build


UNIT_CASES = {
    **{f"metersPerUnit {v}": _usda_metadata("metersPerUnit", v, "metersPerUnit") for v in ("-1", "0", "nan", "inf")},
    **{f"metersPerUnit {v}": _usda_metadata("metersPerUnit", v, "metersPerUnit", "accepts") for v in ("1e-320",)},
    "metersPerUnit -inf": _usda_metadata("metersPerUnit", "-inf", "metersPerUnit"),
    **{
        f"timeCodesPerSecond {v}": _usda_metadata("timeCodesPerSecond", v, "timeCodesPerSecond")
        for v in ("-1", "0", "nan", "inf", "1e-320", "1e308")
    },
    **{
        f"framesPerSecond {v}": _usda_metadata("framesPerSecond", v, "framesPerSecond")
        for v in ("-1", "0", "nan", "inf", "1e-320")
    },
}
"""Units and rates that are not positive and finite (19.1: metersPerUnit -1 thinned a 22 degree rotation away as
"max -0 mm, within tolerance"; 0, NaN, inf were internal errors)."""

USD_CASES: dict[str, Callable[[Path], tuple[str, tuple[str, ...]]]] = {
    **UNIT_CASES,
    "usdc magic then random bytes": _random_usdc,
    "usdc header then random bytes": _damaged_usdc,
    **{f"usdc truncated to {keep:.0%}": _truncated_usdc(keep) for keep in (0.1, 0.5, 0.9, 0.99)},
    "garbage usda": _garbage_usda,
    "usda with a non-UTF-8 byte": _non_utf8_usda,
    "random usdz": _random_usdz,
    **{
        f"{case} ({suffix})": _anim_edit(suffix, edit, *needles)
        for case, (edit, *needles) in ANIM_EDITS.items()
        for suffix in (".usda", ".usdc")
    },
}


@pytest.fixture(scope="module")
def usd_batch(tmp_path_factory: pytest.TempPathFactory) -> Batch:
    batch = Batch(tmp_path_factory.mktemp("bad_usd"))
    for case, build in USD_CASES.items():
        batch.add(case, build)
    return batch.run()


@pytest.mark.parametrize("case", list(USD_CASES))
def test_bad_usd_is_refused_in_one_line(usd_batch: Batch, case: str) -> None:
    usd_batch.check(case)


def test_bad_usd_batch_prints_nothing_but_the_errors(usd_batch: Batch) -> None:
    usd_batch.check_stderr_is_only_these_errors()


def test_one_bad_usd_alone_exits_2_with_one_line(tmp_path: Path) -> None:
    name, needles = _anim_edit(".usda", _zero_quaternion, "zero-length quaternion")(tmp_path)
    refused(tmp_path, name, *needles)


def test_usd_without_skel_animation_says_there_is_nothing_to_do(tmp_path: Path) -> None:
    """Not a failure: exit 0 and a warning that there is nothing to reduce. What the code does today: it still
    writes the (unchanged) copy and the report, so a pipeline finds the output it expects; the input is intact."""
    from pxr import Usd, UsdGeom

    stage = Usd.Stage.CreateNew(str(tmp_path / "static.usda"))
    UsdGeom.Xform.Define(stage, "/World")
    UsdGeom.Cube.Define(stage, "/World/Box")
    stage.GetRootLayer().Save()
    before = (tmp_path / "static.usda").read_bytes()
    proc = kfusd("compress", "static.usda", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert "Traceback" not in proc.stderr and "error" not in proc.stderr
    assert "no SkelAnimation prims: nothing to reduce" in proc.stderr, proc.stderr
    assert "static.usda" in proc.stderr
    assert (tmp_path / "static.usda").read_bytes() == before
    copy = Usd.Stage.Open(str(tmp_path / "static.kf.usda"))
    assert [str(p.GetPath()) for p in copy.Traverse()] == ["/World", "/World/Box"]
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")], "a temporary file was left"


# --------------------------------------------------------------------------------------------- BVH


def _bvh_case(make: Callable[[], bytes], *needles: str) -> Callable[[Path], tuple[str, tuple[str, ...]]]:
    def build(folder: Path) -> tuple[str, tuple[str, ...]]:
        (folder / "bad.bvh").write_bytes(make())
        return "bad.bvh", needles

    return build


def _truncated_bvh(keep: float) -> bytes:
    text = bvh_text()
    return text[: int(len(text) * keep)].encode()


def _edited_bvh(old: str, new: str) -> Callable[[], bytes]:
    def make() -> bytes:
        text = bvh_text()
        assert old in text
        return text.replace(old, new, 1).encode()

    return make


def _damaged_numbers(seed: int) -> Callable[[], bytes]:
    """Punctuation bytes written over three random digits (offsets or motion values): always invalid."""

    def make() -> bytes:
        rng = np.random.default_rng(seed)
        data = bytearray(bvh_text(seed=seed).encode())
        digits = [i for i, b in enumerate(data) if chr(b).isdigit()]
        for pos in rng.choice(digits, size=3, replace=False):
            data[pos] = int(rng.choice(list(b"!#$%&()*/:;<=>?@[]^_`{|}~")))
        return bytes(data)

    return make


def _far_rest_pose() -> bytes:
    """Every OFFSET within the limit, their sum along the chain past it."""
    text = bvh_text().replace("OFFSET 0.0 10.0 0.0", "OFFSET 0.0 9e14 0.0")
    return text.replace("OFFSET 1.0 5.0 0.5", "OFFSET 0 9e14 0").encode()


BVH_CASES: dict[str, Callable[[Path], tuple[str, tuple[str, ...]]]] = {
    **{f"truncated to {k:.0%}": _bvh_case(lambda k=k: _truncated_bvh(k)) for k in (0.0, 0.05, 0.3, 0.62, 0.97)},
    "truncated at a line end": _bvh_case(lambda: bvh_text().rsplit("\n", 3)[0].encode() + b"\n", "truncated"),
    "negative frame time": _bvh_case(_edited_bvh("Frame Time: 0.0333333", "Frame Time: -1"), "Frame Time"),
    "frames too many": _bvh_case(_edited_bvh("Frames: 30", "Frames: 31"), "truncated"),
    "absurd frame count": _bvh_case(_edited_bvh("Frames: 30", "Frames: 99999999999999999999"), "truncated"),
    "unknown channel": _bvh_case(_edited_bvh("Zrotation Yrotation", "Zrotation Wrotation"), "unknown channel"),
    "NaN offset": _bvh_case(_edited_bvh("OFFSET 0.0 10.0 0.0", "OFFSET 0.0 nan 0.0"), "NaN"),
    "joint left open": _bvh_case(_edited_bvh("\n\t}\n}\nMOTION", "\n\t}\nMOTION"), "MOTION before"),
    "no HIERARCHY": _bvh_case(_edited_bvh("HIERARCHY", "HIERARCHIE"), "expected HIERARCHY"),
    "Inf motion value": _bvh_case(lambda: re.sub(r"(Frame Time: \S+\n)\S+", r"\1inf", bvh_text()).encode(), "NaN"),
    "NUL byte": _bvh_case(_edited_bvh("ROOT", "RO\0OT"), "NUL"),
    "binary junk": _bvh_case(lambda: np.random.default_rng(1).bytes(3000)),
    **{f"damaged digits (seed {s})": _bvh_case(_damaged_numbers(s)) for s in range(4)},
    "Frame Time 1e-320": _bvh_case(_edited_bvh("Frame Time: 0.0333333", "Frame Time: 1e-320"), "Frame Time"),
    "Frame Time 1e308": _bvh_case(_edited_bvh("Frame Time: 0.0333333", "Frame Time: 1e308"), "Frame Time"),
    "Frame Time 0": _bvh_case(_edited_bvh("Frame Time: 0.0333333", "Frame Time: 0"), "Frame Time"),
    "OFFSET 1.5e308": _bvh_case(_edited_bvh("OFFSET 0.0 0.0 0.0", "OFFSET 1.5e308 0.0 0.0"), "OFFSET"),
    "OFFSET plus position overflowing": _bvh_case(
        lambda: re.sub(
            r"(Frame Time: \S+\n)\S+", r"\g<1>1.7e308", bvh_text().replace("OFFSET 0.0 0.0 0.0", "OFFSET 1e15 0 0", 1)
        ).encode(),
        "OFFSET plus position",
    ),
    "rest pose past 1e15": _bvh_case(_far_rest_pose, "rest pose"),
}


@pytest.fixture(scope="module")
def bvh_batch(tmp_path_factory: pytest.TempPathFactory) -> Batch:
    batch = Batch(tmp_path_factory.mktemp("bad_bvh"))
    for case, build in BVH_CASES.items():
        batch.add(case, build)
    return batch.run()


@pytest.mark.parametrize("case", list(BVH_CASES))
def test_bad_bvh_is_refused_in_one_line(bvh_batch: Batch, case: str) -> None:
    bvh_batch.check(case)


def test_bad_bvh_batch_prints_nothing_but_the_errors(bvh_batch: Batch) -> None:
    bvh_batch.check_stderr_is_only_these_errors()


def test_one_bad_bvh_alone_exits_2_with_one_line_and_its_line_number(tmp_path: Path) -> None:
    (tmp_path / "bad.bvh").write_bytes(_damaged_numbers(0)())
    line = refused(tmp_path, "bad.bvh", args=("-o", "out.usda"))
    assert line.split(":")[3].strip().isdigit(), line


# --------------------------------------------------------------------------------------------- limits


def _big_bvh(path: Path, megabytes: int) -> Path:
    """A valid BVH of about ``megabytes`` MB: the small hierarchy and one motion line repeated."""
    head, _, motion = bvh_text(frames=2).partition("Frames: 2\n")
    line = motion.splitlines()[1] + "\n"
    frames = megabytes * 1_000_000 // len(line)
    with path.open("w") as f:
        f.write(head + f"Frames: {frames}\nFrame Time: 0.0333333\n")
        for _ in range(frames // 1000):
            f.write(line * 1000)
        f.write(line * (frames % 1000))
    return path


@pytest.fixture
def big_bvh(tmp_path: Path):
    path = _big_bvh(tmp_path / "big.bvh", 100)
    yield path
    path.unlink()


def test_bvh_too_big_for_the_memory_is_refused_before_reading(big_bvh: Path) -> None:
    """100 MB of BVH text needs about 1.6 GB to parse; under a 1 GiB address-space limit it is refused up front."""
    line = refused(big_bvh.parent, big_bvh.name, "needs about", "of memory", memory_limit=MEMORY_LIMIT_BYTES)
    assert "KFUSD_MAX_MEMORY" in line


def test_without_the_memory_check_the_same_bvh_runs_out_of_memory(big_bvh: Path) -> None:
    """The control: with the budget lifted (KFUSD_MAX_MEMORY=100GB) the reader really does run out of memory
    under the same limit -- the refusal above is what stands between the user and a crash. (The CLI turns a
    MemoryError into a generic exit-2 "out of memory" line since 767ce0c; the refusal says how much is needed.)"""
    proc = kfusd(
        "compress", big_bvh.name, cwd=big_bvh.parent, memory_limit=MEMORY_LIMIT_BYTES, env={"KFUSD_MAX_MEMORY": "100GB"}
    )
    # exactly 2 (bad input / the environment), one line: a mutation to exit 1 ("check failed") went unnoticed
    assert_one_line_error(proc, 2, "out of memory")
    assert "needs about" not in proc.stderr, proc.stderr


def test_memory_budget_from_the_environment(tmp_path: Path) -> None:
    (tmp_path / "clip.bvh").write_text(bvh_text(frames=2000))
    line = refused(tmp_path, "clip.bvh", "needs about", env={"KFUSD_MAX_MEMORY": "1MB"})
    assert "only 977 KiB is available" in line, line
    assert_one_line_error(
        kfusd("compress", "clip.bvh", cwd=tmp_path, env={"KFUSD_MAX_MEMORY": "lots"}), 2, "KFUSD_MAX_MEMORY"
    )


def test_available_memory_follows_the_address_space_limit() -> None:
    import subprocess
    import sys

    from robustness_helpers import ROOT, _limit_memory

    code = "from kfusd import limits; print(limits.available_memory(), limits.memory_budget())"
    proc = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        env={"PYTHONPATH": str(ROOT), "OPENBLAS_NUM_THREADS": "1"},
        preexec_fn=lambda: _limit_memory(MEMORY_LIMIT_BYTES),
        check=True,
    )
    available, budget = map(int, proc.stdout.split())
    assert 0 < available < MEMORY_LIMIT_BYTES and budget == int(available * 0.8)


def test_parse_and_format_sizes() -> None:
    from kfusd.limits import format_bytes, parse_bytes

    assert parse_bytes("1000") == 1000 and parse_bytes("1.5GiB") == 3 * 2**29 and parse_bytes("500 MB") == 5 * 10**8
    assert (
        format_bytes(3 * 2**29) == "1.5 GiB" and format_bytes(12 * 2**20) == "12 MiB" and format_bytes(800) == "800 B"
    )
    for bad in ("", "lots", "-1GB", "1XB"):
        with pytest.raises(ValueError):
            parse_bytes(bad)


def _sparse(path: Path, size: int) -> Path:
    with path.open("wb") as f:
        f.truncate(size)
    return path


FIVE_GIB = 5 * 2**30


def test_bvh_over_the_file_size_limit_is_refused(tmp_path: Path) -> None:
    _sparse(tmp_path / "huge.bvh", FIVE_GIB)
    refused(tmp_path, "huge.bvh", "5.0 GiB", "kfusd reads files up to 4.0 GiB", memory_limit=MEMORY_LIMIT_BYTES)


@pytest.mark.parametrize("suffix", [".glb", ".gltf"])
def test_gltf_over_the_file_size_limit_is_refused(tmp_path: Path, suffix: str) -> None:
    _sparse(tmp_path / f"huge{suffix}", FIVE_GIB)
    refused(tmp_path, f"huge{suffix}", "kfusd reads files up to", memory_limit=MEMORY_LIMIT_BYTES)


@pytest.mark.parametrize("suffix", [".usdc", ".usdz"])
def test_usd_over_the_file_size_limit_is_refused(tmp_path: Path, suffix: str) -> None:
    _sparse(tmp_path / f"huge{suffix}", FIVE_GIB)
    refused(tmp_path, f"huge{suffix}", "5.0 GiB", "kfusd reads files up to")


def test_usd_samples_too_many_for_the_memory_are_refused_before_the_arrays_are_made(tmp_path: Path) -> None:
    """The USD reader checks each channel's len(times) x elements x components against the memory budget before
    it builds the numpy array: 120 frames x 40 joints x 4 rotation components (16 bytes each planned) do not fit
    a 50 KB budget; with 100 MB the same file is read."""
    _usd_character(tmp_path / "char.usda", n_frames=120, joints=40)
    line = refused(
        tmp_path, "char.usda", "/Char/Skel/Anim.rotations", "19200 elements", env={"KFUSD_MAX_MEMORY": "50KB"}
    )
    assert "needs about 300 KiB" in line, line
    proc = kfusd("compress", "char.usda", "--dry-run", cwd=tmp_path, env={"KFUSD_MAX_MEMORY": "100MB"})
    assert proc.returncode == 0, proc.stderr


def test_zero_filled_accessor_of_2_26_times_is_refused_without_allocating(tmp_path: Path) -> None:
    doc, blob = small_gltf_doc()
    del doc["accessors"][0]["bufferView"]
    doc["accessors"][0]["count"] = 2**26
    name = _glb(tmp_path, doc, blob, "zeros.glb")
    refused(tmp_path, name, "accessor 0", "needs about 1.5 GiB", "KFUSD_MAX_MEMORY", memory_limit=MEMORY_LIMIT_BYTES)


def test_external_bin_over_the_file_size_limit_is_refused_before_reading(tmp_path: Path) -> None:
    """The .bin beside a .gltf is checked like the .gltf itself: a 5 GiB buffer file is refused before it is read
    (under the 1 GiB limit, reading it would be a MemoryError, exit 3)."""
    doc, blob = small_gltf_doc()
    write_gltf(tmp_path / "scene.gltf", doc, blob)
    with (tmp_path / "scene.bin").open("r+b") as f:
        f.truncate(FIVE_GIB)
    refused(tmp_path, "scene.gltf", "buffer 0", "'scene.bin' is 5.0 GiB", memory_limit=MEMORY_LIMIT_BYTES)


def test_gltf_size_limit_follows_the_environment(tmp_path: Path) -> None:
    """KFUSD_MAX_INPUT_BYTES lowers the limit for the .gltf and for its .bin alike; the same files pass without it."""
    doc, blob = small_gltf_doc()
    write_gltf(tmp_path / "scene.gltf", doc, blob)
    with (tmp_path / "scene.bin").open("ab") as f:
        f.write(bytes(4096))  # a .bin longer than its byteLength is read (the tail is ignored)
    gltf_size, bin_size = (tmp_path / "scene.gltf").stat().st_size, (tmp_path / "scene.bin").stat().st_size
    assert gltf_size < bin_size
    line = refused(tmp_path, "scene.gltf", "kfusd reads files up to", env={"KFUSD_MAX_INPUT_BYTES": str(gltf_size - 1)})
    assert "buffer 0" not in line, line
    line = refused(tmp_path, "scene.gltf", "buffer 0", env={"KFUSD_MAX_INPUT_BYTES": str(bin_size - 1)})
    assert "'scene.bin'" in line, line
    proc = kfusd("compress", "scene.gltf", "--dry-run", cwd=tmp_path, env={"KFUSD_MAX_INPUT_BYTES": str(bin_size)})
    assert proc.returncode == 0, proc.stderr
