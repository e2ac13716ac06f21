"""Where a glTF file's animation bytes go: per EXT_meshopt_compression bufferView holding animation data, its
mode, filter, byteStride, row count, compressed bytes, the accessors in it (kind, component type, count) and the
filter's bit depth read back from the stored rows (QUATERNION: bits per component; EXPONENTIAL: the widest
mantissa used and the exponents seen). Uncompressed animation views are listed with their plain bytes.

Compare kfusd's ``--meshopt`` output with ``gltfpack -af 0 -c`` on the same input::

    python bench/meshopt_accessors.py OUT.glb [OTHER.glb ...]

Figures are printed, never asserted.
"""

from __future__ import annotations

import json
import struct
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from kfusd.io.gltf_accessors import COMPONENT_DTYPES, TYPE_COMPONENTS, animation_bytes  # noqa: E402

CTYPE = {5120: "BYTE", 5121: "UBYTE", 5122: "SHORT", 5123: "USHORT", 5125: "UINT", 5126: "FLOAT"}


def read_glb(path: Path) -> tuple[dict, bytes]:
    data = path.read_bytes()
    _, _, _ = struct.unpack_from("<III", data, 0)
    n, _ = struct.unpack_from("<II", data, 12)
    doc = json.loads(data[20 : 20 + n])
    rest = 20 + n
    binary = b""
    if rest < len(data):
        m, _ = struct.unpack_from("<II", data, rest)
        binary = data[rest + 8 : rest + 8 + m]
    return doc, binary


def filter_bits(rows: np.ndarray, filt: str) -> str:
    """The bit depth a filter's stored (unfiltered) rows show."""
    if filt == "QUATERNION":
        d3 = rows.view(np.int16).reshape(-1, 4)[:, 3].astype(np.int64)
        bits = sorted({int(np.log2((v | 3) + 1)) + 1 for v in np.unique(d3)})
        return "q" + "/".join(map(str, bits))
    if filt == "EXPONENTIAL":
        v = rows.view(np.int32).reshape(len(rows), -1)
        exp = v >> 24
        mant = (v << 8) >> 8
        width = int(np.ceil(np.log2(np.abs(mant).max() + 1))) + 1 if mant.size else 0
        exps = np.unique(exp)
        return f"m{width} e{exps.min()}..{exps.max()}({len(exps)})"
    return ""


def inspect(path: Path) -> None:
    import meshopt

    doc, binary = read_glb(path)
    views = doc.get("bufferViews") or []
    accessors = doc.get("accessors") or []
    kind_of: dict[int, str] = {}
    for anim in doc.get("animations") or []:
        samplers = anim.get("samplers") or []
        for s in samplers:
            kind_of.setdefault(s["input"], "times")
        for c in anim.get("channels") or []:
            kind_of.setdefault(samplers[c["sampler"]]["output"], c["target"]["path"])
    by_view: dict[int, list[int]] = {}
    for a in sorted(kind_of):
        by_view.setdefault(accessors[a].get("bufferView", -1), []).append(a)
    print(f"== {path.name}: animation bytes {animation_bytes(doc)}; {len(kind_of)} accessors, {len(by_view)} views")
    print(f"{'view':>4} {'mode':10} {'filter':11} {'stride':>6} {'rows':>6} {'bytes':>6} {'B/row':>6}  "
          "bits  accessors (kind ctype count)")  # fmt: skip
    total = 0
    for v, members in sorted(by_view.items()):
        view = views[v]
        ext = (view.get("extensions") or {}).get("EXT_meshopt_compression")
        kinds: dict[tuple, list[int]] = {}
        for a in members:
            acc = accessors[a]
            key = (kind_of[a], CTYPE[acc["componentType"]] + ("n" if acc.get("normalized") else ""), acc["type"])
            kinds.setdefault(key, []).append(acc["count"])
        desc = "; ".join(f"{k[0]} {k[1]} {k[2]} x{len(c)} ({sum(c)} el)" for k, c in sorted(kinds.items()))
        if ext is None:
            elem_bytes = sum(
                accessors[a]["count"]
                * TYPE_COMPONENTS[accessors[a]["type"]]
                * COMPONENT_DTYPES[accessors[a]["componentType"]].itemsize
                for a in members
            )
            print(f"{v:>4} {'plain':10} {'':11} {view.get('byteStride', ''):>6} {'':>6} {elem_bytes:>6} {'':>6}  "
                  f"{'':5} {desc}")  # fmt: skip
            total += elem_bytes
            continue
        comp = bytes(binary[ext.get("byteOffset", 0) : ext.get("byteOffset", 0) + ext["byteLength"]])
        filt = ext.get("filter", "NONE")
        raw = np.asarray(meshopt.decode_gltf_buffer(comp, ext["count"], ext["byteStride"], ext["mode"], None))
        rows = np.ascontiguousarray(raw).view(np.uint8).reshape(ext["count"], ext["byteStride"])
        bits = filter_bits(rows, filt)
        total += ext["byteLength"]
        print(f"{v:>4} {ext['mode']:10} {filt:11} {ext['byteStride']:>6} {ext['count']:>6} {ext['byteLength']:>6} "
              f"{ext['byteLength'] / ext['count']:6.2f}  {bits:5} {desc}")  # fmt: skip
    print(f"     total {total}")


def main(argv: list[str]) -> int:
    for p in argv:
        inspect(Path(p))
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
