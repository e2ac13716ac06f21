"""QA sweep: every guarantee kfusd states, checked on glTF assets the team's corpus does not hold.

For each asset and option set (default, ``--meshopt``, ``--no-quantize``) this runs the CLI as a user would and
prints one row: keys before -> after, animation bytes before -> after, the error kfusd reports, the error three.js
r187 shows (GLTFLoader + MeshoptDecoder + AnimationMixer, tests/node/three_vertices.mjs ``compare``, keys as
stored, NOT renormalized: what a web page plays) over every mesh vertex and every node at every original key time
and midpoint, the Khronos validator's error count, ``kfusd check OUT --against IN`` (verdict and figure), whether
a second run writes the same bytes, whether re-compressing kfusd's own output stays within the bound against the
original (provenance), whether everything that is not animation is kept (JSON outside animations, accessors,
bufferViews and buffers; the bytes of every mesh and skin accessor), and whether the input is untouched.

    python bench/qa_assets.py DIR_OR_FILES... [--options default,meshopt,no-quantize] [--json OUT.json]

Assets: any .glb/.gltf given (the sweep in docs/qa.md used the 2023 copy of the Khronos glTF-Sample-Assets at
DRx3D/glTF-Sample-Assets-OLD@02d48689 plus gltfpack -c outputs of them; they are not committed: big, and
several are CC-BY with trademark terms). Columns marked ``!`` break a stated guarantee.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "bench"))

from common import read_container  # noqa: E402

NODE_MODULES = Path(os.environ.get("KFUSD_NODE_MODULES", ROOT / "tools" / "node_modules"))
VERTICES = ROOT / "tests" / "node" / "three_vertices.mjs"
VALIDATE = ROOT / "tests" / "node" / "validate.mjs"
OPTIONS = {"default": [], "meshopt": ["--meshopt"], "no-quantize": ["--no-quantize"]}
ANIMATION_PARTS = {"animations", "accessors", "bufferViews", "buffers", "extensionsUsed", "extensionsRequired"}


def kfusd(*args: object) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "kfusd", *map(str, args)], capture_output=True, text=True)


def sha(path: Path) -> str:
    digest = hashlib.sha256(path.read_bytes())
    if path.suffix == ".gltf":
        for b in json.loads(path.read_bytes()).get("buffers") or []:
            uri = b.get("uri", "")
            if uri and not uri.startswith("data:") and (path.parent / uri).exists():
                digest.update((path.parent / uri).read_bytes())
    return digest.hexdigest()


def _accessor_digest(doc: dict, buffers: list[bytes], index: int) -> object:
    """An accessor as content: its JSON without placement, and the bytes of its view (the whole compressed
    view for EXT_meshopt_compression)."""
    acc = dict(doc["accessors"][index])
    view_index = acc.pop("bufferView", None)
    offset = acc.pop("byteOffset", 0)
    data = b""
    if view_index is not None:
        view = dict(doc["bufferViews"][view_index])
        ext = (view.get("extensions") or {}).get("EXT_meshopt_compression")
        if ext:
            data = buffers[ext["buffer"]][ext.get("byteOffset", 0) : ext.get("byteOffset", 0) + ext["byteLength"]]
            acc["_meshopt"] = {k: v for k, v in ext.items() if k not in ("buffer", "byteOffset")}
        else:
            start = view.get("byteOffset", 0) + offset
            data = buffers[view["buffer"]][start : view.get("byteOffset", 0) + view["byteLength"]]
        acc["_stride"] = view.get("byteStride")
    acc["_bytes"] = hashlib.sha256(data).hexdigest()
    return acc


def non_animation(path: Path) -> dict:
    """The document outside its animation: JSON parts other than animation storage, and mesh/skin accessors
    resolved to their content."""
    doc, buffers = read_container(path)
    out = {k: v for k, v in doc.items() if k not in ANIMATION_PARTS}
    meshes = json.loads(json.dumps(doc.get("meshes") or []))
    for mesh in meshes:
        for prim in mesh.get("primitives") or []:
            for key in ("attributes",):
                prim[key] = {a: _accessor_digest(doc, buffers, i) for a, i in (prim.get(key) or {}).items()}
            if "indices" in prim:
                prim["indices"] = _accessor_digest(doc, buffers, prim["indices"])
            prim["targets"] = [
                {a: _accessor_digest(doc, buffers, i) for a, i in t.items()} for t in prim.get("targets") or []
            ]
    out["meshes"] = meshes
    skins = json.loads(json.dumps(doc.get("skins") or []))
    for skin in skins:
        if "inverseBindMatrices" in skin:
            skin["inverseBindMatrices"] = _accessor_digest(doc, buffers, skin["inverseBindMatrices"])
    out["skins"] = skins
    images = json.loads(json.dumps(doc.get("images") or []))
    for image in images:
        if "bufferView" in image:
            view = doc["bufferViews"][image.pop("bufferView")]
            start = view.get("byteOffset", 0)
            image["_bytes"] = hashlib.sha256(buffers[view["buffer"]][start : start + view["byteLength"]]).hexdigest()
    out["images"] = images
    used = set(doc.get("extensionsUsed") or []) - {"EXT_meshopt_compression"}
    out["extensionsUsed"] = sorted(used)
    return out


def diff_keys(a: dict, b: dict) -> list[str]:
    return sorted(k for k in set(a) | set(b) if a.get(k) != b.get(k))


def validator_errors(path: Path) -> tuple[int, list[str]]:
    proc = subprocess.run(["node", str(VALIDATE), str(NODE_MODULES), str(path)], capture_output=True, text=True)
    try:
        rep = json.loads(proc.stdout.splitlines()[0])
    except (IndexError, json.JSONDecodeError):
        return -1, [proc.stderr.strip()[-200:]]
    # images left beside the input (kfusd notes that relative URIs must be copied): not the output's fault
    errors = [m for m in rep["messages"] if m["severity"] == 0]
    errors = [m for m in errors if not (m["code"] == "IO_ERROR" and m["pointer"].startswith("/images/"))]
    return len(errors), sorted({m["code"] for m in errors})


def three_compare(original: Path, other: Path) -> dict | str:
    proc = subprocess.run(
        ["node", str(VERTICES), str(NODE_MODULES), "compare", str(original), str(other)], capture_output=True, text=True
    )
    if proc.returncode != 0:
        return proc.stderr.strip().splitlines()[-1][:200] if proc.stderr.strip() else f"exit {proc.returncode}"
    return json.loads(proc.stdout)


def check_against(final: Path, source: Path) -> tuple[str, float | None]:
    proc = kfusd("check", final, "--against", source, "--json")
    try:
        res = json.loads(proc.stdout)["results"][0]
    except (json.JSONDecodeError, KeyError, IndexError):
        return f"exit {proc.returncode}: {proc.stderr.strip()[-120:]}", None
    m = res.get("max_error_m")
    return ("ok" if res.get("passed") else res.get("status", "fail")), (m * 1e3 if m is not None else None)


def out_name(work: Path, src: Path, tag: str) -> Path:
    suffix = ".glb" if src.suffix == ".glb" else ".gltf"
    return work / f"{src.stem}.{tag}{suffix}"


def run_one(src: Path, option: str, work: Path) -> dict:
    row: dict = {"asset": src.name, "option": option}
    input_sha = sha(src)
    out = out_name(work, src, option)
    report = work / f"{src.stem}.{option}.report.json"
    proc = kfusd("compress", src, "-o", out, "--report", report, "-q", *OPTIONS[option])
    if proc.returncode != 0:
        row["error"] = f"exit {proc.returncode}: {proc.stderr.strip()[-200:]}"
        return row
    rep = json.loads(report.read_text())
    s = rep["summary"]
    row["keys"] = f"{rep['keys_before']}->{rep['keys_after']}"
    ab = rep["output"].get("animation_bytes") or {}
    anim_before = (rep["input"].get("animation_bytes") or {}).get("bytes", "?")
    row["anim_B"] = f"{anim_before}->{ab.get('bytes', '?')}"
    reported = max(s.get("max_position_error_mm") or 0.0, s.get("max_vertex_error_mm") or 0.0)
    row["reported_mm"] = reported
    row["bound_mm"] = max((b.get("max_error_m") or 0) * 1e3 for b in (rep["options"].get("bounds") or [{}])) or None
    cmp = three_compare(src, out)
    if isinstance(cmp, str):
        row["three_mm"] = cmp
    else:
        row["three_mm"] = max(cmp["vertex_max_m"], cmp["node_max_m"]) * 1e3
        row["three_joint_mm"] = cmp["joint_max_m"] * 1e3
    row["validator"], codes = validator_errors(out)
    if codes:
        row["validator_codes"] = codes
    row["check"], row["check_mm"] = check_against(out, src)
    (work / "again").mkdir(exist_ok=True)
    again = out_name(work / "again", src, option)
    kfusd("compress", src, "-o", again, "-q", *OPTIONS[option])
    row["repeat_identical"] = again.exists() and sha(again) == sha(out)
    twice = out_name(work, src, option + ".twice")
    proc2 = kfusd("compress", out, "-o", twice, "-q", *OPTIONS[option])
    if proc2.returncode != 0:
        row["recompress"] = f"exit {proc2.returncode}: {proc2.stderr.strip()[-160:]}"
    else:
        verdict, mm = check_against(twice, src)
        cmp2 = three_compare(src, twice)
        t2 = max(cmp2["vertex_max_m"], cmp2["node_max_m"]) * 1e3 if not isinstance(cmp2, str) else None
        row["recompress"] = f"check {verdict} {mm:.4g} mm, three.js {t2:.4g} mm" if mm is not None and t2 else verdict
        row["recompress_three_mm"] = t2
    a, b = non_animation(src), non_animation(out)
    row["non_anim_diff"] = diff_keys(a, b)
    row["input_untouched"] = sha(src) == input_sha
    return row


def flags(row: dict) -> list[str]:
    bad = []
    bound = row.get("bound_mm") or 1.0
    three = row.get("three_mm")
    if isinstance(three, float) and three > bound * 1.05:
        bad.append("three.js over bound")
    joints = row.get("three_joint_mm")
    if isinstance(joints, float) and joints > row["reported_mm"] * (1 + 1e-3) + 1e-6:
        bad.append("reported < three.js joints")
    if row.get("validator") not in (0, None):
        bad.append("validator")
    if row.get("check") not in ("ok", None):
        bad.append("check")
    if row.get("repeat_identical") is False:
        bad.append("not byte-identical")
    t2 = row.get("recompress_three_mm")
    if isinstance(t2, float) and t2 > bound * 1.05:
        bad.append("recompress over bound")
    if row.get("non_anim_diff"):
        bad.append("non-animation changed")
    if row.get("input_untouched") is False:
        bad.append("input modified")
    if "error" in row:
        bad.append("failed")
    return bad


def fmt(v: object) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    if isinstance(v, list):
        return ",".join(map(str, v)) or "-"
    return "-" if v is None else str(v)


COLUMNS = [
    "asset",
    "option",
    "keys",
    "anim_B",
    "reported_mm",
    "three_mm",
    "validator",
    "check",
    "check_mm",
    "repeat_identical",
    "recompress",
    "non_anim_diff",
    "input_untouched",
]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("inputs", nargs="+", type=Path)
    ap.add_argument("--options", default="default,meshopt,no-quantize")
    ap.add_argument("--json", type=Path)
    ap.add_argument("--work", type=Path, help="keep outputs here (default: a temporary folder)")
    args = ap.parse_args(argv)
    files: list[Path] = []
    for p in args.inputs:
        files += sorted(q for q in p.rglob("*") if q.suffix in (".glb", ".gltf")) if p.is_dir() else [p]
    work = args.work or Path(tempfile.mkdtemp(prefix="kfusd_qa_"))
    work.mkdir(parents=True, exist_ok=True)
    rows = []
    print("| " + " | ".join(COLUMNS + ["flags"]) + " |")
    print("|" + "---|" * (len(COLUMNS) + 1))
    for src in files:
        for option in args.options.split(","):
            row = run_one(src, option, work)
            row["flags"] = flags(row)
            rows.append(row)
            cells = [fmt(row.get(c, row.get("error") if c == "keys" else None)) for c in COLUMNS]
            print("| " + " | ".join(cells + [", ".join(row["flags"]) or "ok"]) + " |", flush=True)
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))
    if args.work is None:
        shutil.rmtree(work, ignore_errors=True)
    return 1 if any(r["flags"] for r in rows) else 0


if __name__ == "__main__":
    raise SystemExit(main())
