"""QA (session 7): forged and lying glTF files, each run through the real CLI as a user would.

    python bench/qa2_hostile.py WORK_DIR [CASE ...]

Every case starts from the small skinned rig of bench/qa2_rigs.py (4 joints, 21 frames) and forges one thing:
chunk and byte lengths that lie, strides and offsets that overlap or misalign, JSON that is legal but hostile
(deep nesting, duplicate keys, huge or fractional counts, node cycles, a node with two parents, channels that
repeat a target). For each: ``kfusd compress CASE.glb -o CASE.out.glb`` and ``kfusd check CASE.glb``; one row with
the exit codes, the number of stderr lines, whether a traceback or an output was left, whether the input is
unchanged, and the first stderr line. The promise (docs/robustness.md): a bad input gets exit 2, one line, no
output, input untouched; a valid one is processed.
"""

from __future__ import annotations

import hashlib
import json
import struct
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "bench"))
sys.path.insert(0, str(ROOT / "tests"))

import qa2_rigs  # noqa: E402
from builders.gltf import glb_bytes  # noqa: E402


def base() -> tuple[dict, bytes]:
    b = qa2_rigs.skinned_rig(joints=4, frames=21)
    return json.loads(json.dumps(b.doc)), bytes(b.bin)


def container(text: bytes, blob: bytes, chunks: list[tuple[int, bytes]] | None = None, total: int | None = None):
    """A GLB of raw chunks: JSON ``text`` and BIN ``blob`` (padded), or the given (type, data) chunks."""
    chunks = chunks if chunks is not None else [(0x4E4F534A, text), (0x004E4942, blob)]
    body = b""
    for kind, data in chunks:
        body += struct.pack("<II", len(data), kind) + data
    return struct.pack("<4sII", b"glTF", 2, total if total is not None else 12 + len(body)) + body


def json_text(doc: dict) -> bytes:
    t = json.dumps(doc).encode()
    return t + b" " * (-len(t) % 4)


def pad(blob: bytes) -> bytes:
    return blob + b"\0" * (-len(blob) % 4)


def _doc_case(edit: Callable[[dict], None]) -> Callable[[], bytes]:
    def make() -> bytes:
        doc, blob = base()
        edit(doc)
        return glb_bytes(doc, blob)

    return make


def _stride_overlap(d: dict) -> None:
    out = d["animations"][0]["samplers"][0]["output"]
    d["bufferViews"][d["accessors"][out]["bufferView"]]["byteStride"] = 4


def _misaligned(d: dict) -> None:
    out = d["animations"][0]["samplers"][0]["output"]
    acc = d["accessors"][out]
    acc["byteOffset"] = 2
    acc["count"] -= 1


def _cycle(d: dict) -> None:
    d["nodes"][4]["children"] = [1]


def _two_parents(d: dict) -> None:
    d["nodes"][0]["children"].append(3)


def _repeat_target(d: dict) -> None:
    a = d["animations"][0]
    a["channels"].append({"sampler": 1, "target": dict(a["channels"][0]["target"])})


def _deep_extras(d: dict) -> None:
    x: dict = {}
    for _ in range(100_000):
        x = {"a": x}
    d["extras"] = x


def _set_count(value: object) -> Callable[[dict], None]:
    def edit(d: dict) -> None:
        d["accessors"][d["animations"][0]["samplers"][0]["input"]]["count"] = value

    return edit


def _deep_json() -> bytes:
    doc, blob = base()
    text = json.dumps(doc).encode()
    text = text[:-1] + b', "extras": ' + b"[" * 200_000 + b"]" * 200_000 + b"}"
    return container(text + b" " * (-len(text) % 4), pad(blob))


def _duplicate_key() -> bytes:
    doc, blob = base()
    other = json.loads(json.dumps(doc["animations"]))
    other[0]["channels"] = other[0]["channels"][:1]
    doc["buffers"] = [{"byteLength": len(blob)}]
    text = json.dumps(doc).encode()[:-1] + b', "animations": ' + json.dumps(other).encode() + b"}"
    return container(text + b" " * (-len(text) % 4), pad(blob))


def _header_short() -> bytes:
    doc, blob = base()
    g = glb_bytes(doc, blob)
    return g + b"\0" * 64  # 64 bytes after the length the header states


def _json_chunk_long() -> bytes:
    doc, blob = base()
    g = bytearray(glb_bytes(doc, blob))
    n = struct.unpack_from("<I", g, 12)[0]
    struct.pack_into("<I", g, 12, n + 4096)
    return bytes(g)


def _bin_chunk_short() -> bytes:
    doc, blob = base()
    doc["buffers"] = [{"byteLength": len(blob)}]
    return container(json_text(doc), pad(blob)[: len(blob) // 2])


def _buffer_length_short() -> bytes:
    doc, blob = base()
    doc["buffers"] = [{"byteLength": len(blob) - 64}]
    return container(json_text(doc), pad(blob))


def _bin_padded_long() -> bytes:
    doc, blob = base()
    doc["buffers"] = [{"byteLength": len(blob)}]
    return container(json_text(doc), pad(blob) + b"\0" * 1000)


def _two_bin_chunks() -> bytes:
    doc, blob = base()
    doc["buffers"] = [{"byteLength": len(blob)}]
    return container(b"", b"", [(0x4E4F534A, json_text(doc)), (0x004E4942, pad(blob)), (0x004E4942, pad(blob))])


def _unknown_chunk_first() -> bytes:
    doc, blob = base()
    doc["buffers"] = [{"byteLength": len(blob)}]
    return container(b"", b"", [(0x4E4F534A, json_text(doc)), (0x12345678, b"junk" * 4), (0x004E4942, pad(blob))])


def _bom() -> bytes:
    doc, blob = base()
    doc["buffers"] = [{"byteLength": len(blob)}]
    text = b"\xef\xbb\xbf" + json.dumps(doc).encode()
    return container(text + b" " * (-len(text) % 4), pad(blob))


CASES: dict[str, Callable[[], bytes]] = {
    "valid": _doc_case(lambda d: None),
    "header_length_short": _header_short,
    "json_chunk_length_long": _json_chunk_long,
    "bin_chunk_short": _bin_chunk_short,
    "buffer_bytelength_short": _buffer_length_short,
    "bin_padded_long": _bin_padded_long,
    "two_bin_chunks": _two_bin_chunks,
    "unknown_chunk_before_bin": _unknown_chunk_first,
    "json_bom": _bom,
    "stride_overlap": _doc_case(_stride_overlap),
    "misaligned_offset": _doc_case(_misaligned),
    "node_cycle": _doc_case(_cycle),
    "node_two_parents": _doc_case(_two_parents),
    "channel_target_repeated": _doc_case(_repeat_target),
    "deep_extras": _doc_case(_deep_extras),
    "deep_json_arrays": _deep_json,
    "duplicate_key": _duplicate_key,
    "count_huge_float": _doc_case(_set_count(1e300)),
    "count_fraction": _doc_case(_set_count(20.5)),
    "count_negative": _doc_case(_set_count(-1)),
    "count_bool": _doc_case(_set_count(True)),
    "count_string": _doc_case(_set_count("21")),
}


def run(work: Path, name: str) -> dict:
    src = work / f"{name}.glb"
    try:
        src.write_bytes(CASES[name]())
    except RecursionError:
        return {"case": name, "note": "could not build (recursion)"}
    digest = hashlib.sha256(src.read_bytes()).hexdigest()
    out = work / f"{name}.out.glb"
    row: dict = {"case": name}
    for label, args in (("compress", ["compress", src, "-o", out]), ("check", ["check", src])):
        p = subprocess.run(
            [sys.executable, "-m", "kfusd", *map(str, args)], capture_output=True, text=True, timeout=600
        )
        lines = p.stderr.strip().splitlines()
        row[label] = {
            "rc": p.returncode,
            "lines": len(lines),
            "traceback": "Traceback" in p.stderr,
            "first": lines[0][:300] if lines else "",
        }
    row["output_left"] = out.exists()
    row["input_untouched"] = hashlib.sha256(src.read_bytes()).hexdigest() == digest
    return row


def main(argv: list[str]) -> int:
    if not argv:
        print(__doc__)
        return 2
    work = Path(argv[0])
    work.mkdir(parents=True, exist_ok=True)
    for name in argv[1:] or list(CASES):
        print(json.dumps(run(work, name)), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
