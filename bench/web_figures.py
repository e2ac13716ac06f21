"""Issue 18's web storage on real files: kfusd's default (quantized) and ``--meshopt`` outputs beside
``--no-quantize``, judged as a web page plays them.

For each input glTF: ``kfusd compress IN -o OUT --max-error 1mm [--no-quantize | --meshopt]`` (the real CLI),
then per output: animation bytes (:func:`kfusd.io.gltf_accessors.animation_bytes`), the file's gzip -9 size
(mtime 0), the Khronos validator's error count, and the worst node distance three.js r187 (GLTFLoader with
MeshoptDecoder set, AnimationMixer) shows between the output and the input at every original key time and
midpoint, beside the joint error kfusd reports (which includes the quantization).

    python bench/web_figures.py                       # CesiumMan and cmu_01_01 (converted to glb first)
    python bench/web_figures.py IN.glb ...            # other files

Needs ``scripts/setup-node.sh`` (tools/node_modules) and the web extra. Figures are printed, not asserted.
"""

from __future__ import annotations

import argparse
import gzip
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
CORPUS = ROOT.parent / "shared" / "corpus"
NODE = ROOT / "tools" / "node_modules"
RUNS = {"no-quantize": ["--no-quantize"], "default": [], "meshopt": ["--meshopt"]}


def kfusd(*args: str) -> None:
    subprocess.run([sys.executable, "-m", "kfusd", *args, "--no-config", "-q"], check=True)


def three_positions(path: Path, times: np.ndarray, folder: Path) -> dict[str, np.ndarray]:
    request = folder / "times.json"
    request.write_text(json.dumps({"0": times.tolist()}))
    script = ROOT / "tests" / "node" / "three_playback.mjs"
    out = subprocess.run(["node", str(script), str(NODE), str(path), str(request)], capture_output=True, check=True)
    anim = json.loads(out.stdout)["animations"][0]
    return {n: np.asarray(p) for n, p in anim["positions"].items()}


def validator_errors(path: Path) -> int:
    script = ROOT / "tests" / "node" / "validate.mjs"
    out = subprocess.run(["node", str(script), str(NODE), str(path)], capture_output=True, text=True)
    return int(json.loads(out.stdout.splitlines()[0])["numErrors"])


def measure(src: Path, folder: Path) -> None:
    from kfusd.io.gltf import GltfDocument
    from kfusd.io.gltf_accessors import animation_bytes
    from kfusd.io.gltf_read import load_container

    clip = GltfDocument.open(src).animations.clips[0]
    keys = clip.sample_times()
    times = np.concatenate([keys, (keys[1:] + keys[:-1]) / 2])
    base = three_positions(src, times, folder)
    mpu = clip.skeleton.meters_per_unit
    gz = len(gzip.compress(src.read_bytes(), compresslevel=9, mtime=0))
    print(
        f"{src.name}: {len(keys)} key times, input animation {animation_bytes(load_container(src).doc)} B, gzip {gz} B"
    )
    print("  run          anim B    gzip B  three.js max mm (keys / mids)  reported joint mm  validator errors")
    for name, flags in RUNS.items():
        out = folder / f"{src.stem}.{name}.glb"
        report = folder / f"{src.stem}.{name}.json"
        kfusd("compress", str(src), "-o", str(out), "--max-error", "1mm", "--report", str(report), *flags)
        played = three_positions(out, times, folder)
        d = np.max([np.linalg.norm(played[n] - p, axis=-1) for n, p in base.items()], axis=0) * mpu * 1e3
        data = json.loads(report.read_text())
        reported = max(a["error"]["joint_origin_max_mm"] or 0.0 for a in data["animations"])
        ab = animation_bytes(load_container(out).doc)
        gz = len(gzip.compress(out.read_bytes(), compresslevel=9, mtime=0))
        print(
            f"  {name:<11} {ab:>7} {gz:>9}  {d[: len(keys)].max():>8.4f} / {d[len(keys) :].max():<8.4f}"
            f"            {reported:>8.4f}  {validator_errors(out):>8}"
        )


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("inputs", nargs="*", type=Path)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        inputs = list(args.inputs)
        if not inputs:
            cmu = folder / "cmu_01_01.glb"
            kfusd("convert", str(CORPUS / "bvh" / "cmu_01_01.bvh"), str(cmu))
            inputs = [CORPUS / "gltf" / "CesiumMan.glb", cmu]
        for src in inputs:
            measure(src, folder)
    return 0


if __name__ == "__main__":
    sys.exit(main())
