"""The whole web pipeline (issue 18.6): kfusd for the animation, gltfpack or gltf-transform for meshes, in both
orders, on real assets; the bytes of each final file and its error, measured three ways.

Each pipeline is a list of shell commands run as a user types them (printed exactly, ``$SRC`` the input, each
step writing the next file). For each final file: file bytes, gzip -9 bytes, animation bytes
(:func:`kfusd.io.gltf_accessors.animation_bytes`), the Khronos validator's error count, ``kfusd check FINAL
--against SOURCE`` (its verdict at 1 mm and its measured error: joints and their 10 cm virtual points), and the
worst node distance three.js r187 shows (GLTFLoader + MeshoptDecoder + AnimationMixer) at every original key
time and midpoint. Figures are printed, never asserted (docs/web.md quotes them).

    python bench/web_pipeline.py [--only CesiumMan cmu_01_03]
"""

from __future__ import annotations

import argparse
import gzip
import json
import shlex
import struct
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from common import CORPUS, GltfFile, file_bytes, kfusd_env, read_container  # noqa: E402
from peers import NODE_MODULES, three_error_m, three_positions, tool_versions, validator_errors  # noqa: E402

from kfusd.convert import convert  # noqa: E402
from kfusd.io.gltf_accessors import animation_bytes  # noqa: E402

BIN = NODE_MODULES / ".bin"
KFUSD = f"{shlex.quote(sys.executable)} -m kfusd"

PIPELINES: dict[str, list[str]] = {
    "kfusd --meshopt": ["kfusd compress $SRC -o a.glb --meshopt"],
    "kfusd --meshopt, then gltf-transform draco": [
        "kfusd compress $SRC -o a.glb --meshopt",
        "gltf-transform draco a.glb b.glb",
    ],
    "kfusd --meshopt, then gltf-transform meshopt": [
        "kfusd compress $SRC -o a.glb --meshopt",
        "gltf-transform meshopt a.glb b.glb",
    ],
    "kfusd --meshopt, then gltfpack -c -af 0": [
        "kfusd compress $SRC -o a.glb --meshopt",
        "gltfpack -i a.glb -o b.glb -c -af 0",
    ],
    "kfusd, then gltfpack -c -af 0 -ar 16": [
        "kfusd compress $SRC -o a.glb",
        "gltfpack -i a.glb -o b.glb -c -af 0 -ar 16",
    ],
    "gltfpack -c -af 0, then kfusd --meshopt": [
        "gltfpack -i $SRC -o a.glb -c -af 0",
        "kfusd compress a.glb -o b.glb --meshopt",
    ],
    "gltf-transform draco, then kfusd --meshopt": [
        "gltf-transform draco $SRC a.glb",
        "kfusd compress a.glb -o b.glb --meshopt",
    ],
}
"""Name -> commands; the last file written is the final one. ``kfusd compress`` is the default 1 mm bound."""


def cli_has_meshopt() -> bool:
    proc = subprocess.run(
        [sys.executable, "-m", "kfusd", "compress", "--help"], capture_output=True, text=True, env=kfusd_env()
    )
    return "--meshopt" in proc.stdout


def run_step(command: str, src: Path, work: Path, meshopt_ok: bool) -> Path:
    """Run one typed command in ``work`` (``$SRC`` -> the input); returns the file it wrote."""
    if not meshopt_ok:
        command = command.replace(" --meshopt", "")
    argv = shlex.split(command.replace("$SRC", shlex.quote(str(src))))
    if argv[0] == "kfusd":
        argv = [sys.executable, "-m", "kfusd", *argv[1:], "--no-config", "-q"]
    else:
        argv[0] = str(BIN / argv[0])
    proc = subprocess.run(argv, cwd=work, capture_output=True, text=True, env=kfusd_env())
    if proc.returncode != 0:
        raise RuntimeError(f"{command}: exit {proc.returncode}: {(proc.stderr or proc.stdout).strip()[-200:]}")
    out = argv[argv.index("-o") + 1] if "-o" in argv else argv[-1]
    return work / out


def without_draco(path: Path, work: Path) -> Path:
    """``path`` itself, or for a file with KHR_draco_mesh_compression a copy without the extension: three.js's
    DRACOLoader decodes in a browser worker, which node lacks. The Draco primitives then load their accessors
    (without bufferViews: zeros); node world positions, which is what is measured, do not depend on mesh data."""
    doc, buffers = read_container(path)
    if "KHR_draco_mesh_compression" not in (doc.get("extensionsUsed") or []):
        return path
    for key in ("extensionsUsed", "extensionsRequired"):
        if key in doc:
            doc[key] = [e for e in doc[key] if e != "KHR_draco_mesh_compression"] or None
            if doc[key] is None:
                del doc[key]
    for mesh in doc.get("meshes") or []:
        for prim in mesh.get("primitives") or []:
            (prim.get("extensions") or {}).pop("KHR_draco_mesh_compression", None)
    text = json.dumps(doc).encode()
    text += b" " * (-len(text) % 4)
    blob = buffers[0] + b"\0" * (-len(buffers[0]) % 4)
    body = struct.pack("<II", len(text), 0x4E4F534A) + text + struct.pack("<II", len(blob), 0x004E4942) + blob
    dest = work / f"{path.stem}.nodraco.glb"
    dest.write_bytes(struct.pack("<III", 0x46546C67, 2, 12 + len(body)) + body)
    return dest


def check(final: Path, src: Path) -> tuple[str, float | None]:
    argv = [sys.executable, "-m", "kfusd", "check", str(final), "--against", str(src), "--no-config", "--json"]
    proc = subprocess.run(argv, capture_output=True, text=True, env=kfusd_env())
    try:
        row = json.loads(proc.stdout)["results"][0]
        return ("ok" if row.get("passed") else "FAIL"), row.get("max_error_m")
    except (ValueError, KeyError, IndexError):
        return f"exit {proc.returncode}: {(proc.stderr or proc.stdout).strip()[-120:]}", None


def pipeline_file(src: Path, label: str, work: Path, meshopt_ok: bool) -> None:
    original = GltfFile.load(src)
    times = {}
    for a, anim in enumerate(original.animations):
        keys = anim.clip.sample_times()
        times[a] = np.unique(np.concatenate([keys, (keys[1:] + keys[:-1]) / 2]))
    reference = three_positions(src, times, work)
    doc, _ = read_container(src)
    size, gz = file_bytes(src), len(gzip.compress(src.read_bytes(), 9, mtime=0))
    print(f"\n== {label}: {size} B, gzip -9 {gz} B, animation {animation_bytes(doc)} B")
    print(
        f"  {'pipeline':<46} {'file B':>9} {'gzip -9 B':>10} {'anim B':>8} {'valid.':>6} {'check 1mm':>9} "
        f"{'check mm':>9} {'three.js mm':>11}"
    )
    finals = {}
    for name, commands in PIPELINES.items():
        folder = work / f"{src.stem}.{len(finals)}"
        folder.mkdir()
        try:
            for command in commands:
                final = run_step(command, src, folder, meshopt_ok)
            finals[name] = final
        except RuntimeError as e:
            print(f"  {name:<46} failed: {str(e)[:140]}")
    errors = validator_errors(list(finals.values()))
    for name, final in finals.items():
        doc, _ = read_container(final)
        verdict, err_m = check(final, src)
        try:
            three = f"{three_error_m(reference, three_positions(without_draco(final, work), times, work)) * 1e3:.4f}"
        except RuntimeError as e:
            three = f"failed: {str(e)[:60]}"
        print(
            f"  {name:<46} {file_bytes(final):>9} {len(gzip.compress(final.read_bytes(), 9, mtime=0)):>10} "
            f"{animation_bytes(doc):>8} {errors.get(final, '-')!s:>6} {verdict:>9} "
            f"{'-' if err_m is None else f'{err_m * 1e3:.4f}':>9} {three:>11}"
        )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", nargs="*", help="stems: CesiumMan Fox cmu_01_03")
    args = parser.parse_args(argv)
    meshopt_ok = cli_has_meshopt()
    print("versions: " + ", ".join(f"{k} {v}" for k, v in tool_versions().items()))
    if not meshopt_ok:
        print("kfusd compress has no --meshopt yet: the kfusd steps run without it")
    for name, commands in PIPELINES.items():
        print(f"  {name}: " + " && ".join(commands))
    with tempfile.TemporaryDirectory(prefix="kfusd-web-") as folder:
        work = Path(folder)
        inputs = [(CORPUS / "gltf" / "CesiumMan.glb", "CesiumMan.glb"), (CORPUS / "gltf" / "Fox.glb", "Fox.glb")]
        bvh = CORPUS / "bvh" / "cmu_01_03.bvh"
        if bvh.exists():
            convert(bvh, work / "cmu_01_03.glb")
            inputs.append((work / "cmu_01_03.glb", "cmu_01_03.glb (kfusd convert)"))
        for src, label in inputs:
            if not args.only or src.stem in args.only:
                pipeline_file(src, label, work, meshopt_ok)
    return 0


if __name__ == "__main__":
    sys.exit(main())
