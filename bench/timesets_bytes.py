"""Shared time sets (issue 18.1): a glTF file's animation bytes with kfusd's key-count objective (before) and its
glTF bytes objective, which chooses key times from few shared time sets where that is smaller (after).

For each glTF file, every clip is reduced in-process as ``kfusd compress FILE`` does at its defaults (the bound
1 mm or 1/2000 of the skeleton's size; every mesh vertex where meshes follow the clip), once with
``objective=KEY_COUNT`` and once with ``objective=gltf_bytes(...)``, and written with the document's own writer
(float storage as the input's: quantization is the writer's opt-in). Printed per file and objective: keys,
distinct time accessors, the objective's priced bytes (also at 2-byte rotation components, the normalized SHORT
the writer will choose), animation bytes of the written file (``kfusd.io.gltf_accessors.animation_bytes``),
gzip -9 of the whole file, the verified error (mm) and the reduction's wall seconds; then animation bytes and
gzip -9 of the same clips written quantized and meshopt-compressed (``web_plan.WebStorage(quantize=True,
meshopt=True)`` within what the bound leaves; the writer's opt-in, not yet the CLI's default). Figures are
printed, never asserted; timings on a shared machine are noisy.

    python bench/timesets_bytes.py FILE.glb... [--rotation-bytes 4]
"""

from __future__ import annotations

import argparse
import dataclasses
import gzip
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from common import read_container  # noqa: E402

from kfusd.compress import document_meshes, mesh_bound  # noqa: E402
from kfusd.io import open_document  # noqa: E402
from kfusd.io.gltf_accessors import animation_bytes  # noqa: E402
from kfusd.io.gltf_write import patch_document, to_glb  # noqa: E402
from kfusd.io.web_plan import WebStorage  # noqa: E402
from kfusd.mesh import mesh_weight_bound  # noqa: E402
from kfusd.model import Kind  # noqa: E402
from kfusd.options import default_options, resolve  # noqa: E402
from kfusd.reduce import reduce_bounded  # noqa: E402
from kfusd.reduce.objective import KEY_COUNT, Objective, gltf_bytes  # noqa: E402
from kfusd.size import skeleton_size_m  # noqa: E402


def run(path: Path, objective: Objective, out: Path) -> dict:
    doc = open_document(path)
    options = default_options()
    meshes = document_meshes(doc, options)
    reduced, keys, error, seconds = [], 0, 0.0, 0.0
    short = gltf_bytes({Kind.ROTATION: 2})
    priced = priced_short = sets = 0.0
    for clip in doc.animations.clips:
        points, mesh_set, _ = mesh_bound(meshes, clip)
        opts = resolve(options, skeleton_size_m(clip))
        weights = opts.max_weight_error
        if mesh_set is not None:
            weights = min(weights, mesh_weight_bound(mesh_set, clip, opts.max_error_m) or weights)
        t0 = time.perf_counter()
        result = reduce_bounded(
            clip,
            max_error_m=opts.max_error_m,
            max_weight_error=weights,
            virtual_distance_m=opts.virtual_distance_m,
            points=points,
            objective=objective,
        )
        seconds += time.perf_counter() - t0
        reduced.append(dataclasses.replace(result.clip, prior=None))
        keys += result.clip.keys
        error = max(error, result.error.position_max_m)
        priced += gltf_bytes().of_clip(result.clip)
        priced_short += short.of_clip(result.clip)
        sets += short.time_sets(result.clip)
    doc.save(reduced, out)
    gltf, _ = read_container(out)
    # the same clips quantized and meshopt-compressed within what the bound leaves (the writer's opt-in)
    web = WebStorage(quantize=True, meshopt=True, budget_m=max(opts.max_error_m - error, 0.0))
    web_doc, blob, _ = patch_document(doc._container.doc, doc._container.buffers, doc._sources, reduced, web=web)
    web_bytes = to_glb(web_doc, blob)
    return {
        "web_animation": animation_bytes(web_doc),
        "web_gzip": len(gzip.compress(web_bytes, 9)),
        "keys": keys,
        "time_sets": int(sets),
        "priced": int(priced),
        "priced_short": int(priced_short),
        "animation": animation_bytes(gltf),
        "gzip": len(gzip.compress(out.read_bytes(), 9)),
        "error_mm": error * 1e3,
        "seconds": seconds,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("files", nargs="+", type=Path)
    parser.add_argument(
        "--rotation-bytes", type=int, default=None, help="rotation component bytes the objective prices"
    )
    args = parser.parse_args()
    after = gltf_bytes({Kind.ROTATION: args.rotation_bytes} if args.rotation_bytes else None)
    head = f"{'file':<18} {'objective':<10} {'keys':>6} {'sets':>5} {'priced':>8} {'priced16':>8}"
    print(head + f" {'anim B':>8} {'gzip B':>8} {'err mm':>7} {'s':>6} {'q+mo anim':>9} {'q+mo gzip':>9}")
    with tempfile.TemporaryDirectory() as tmp:
        for path in args.files:
            raw = len(gzip.compress(path.read_bytes(), 9))
            gltf, _ = read_container(path)
            print(f"{path.name:<18} {'input':<10} {'':>6} {'':>5} {'':>8} {'':>8} {animation_bytes(gltf):>8} {raw:>8}")
            for label, objective in (("keys", KEY_COUNT), ("bytes", after)):
                row = run(path, objective, Path(tmp) / f"{label}{path.suffix}")
                print(
                    f"{path.name:<18} {label:<10} {row['keys']:>6} {row['time_sets']:>5} {row['priced']:>8} "
                    f"{row['priced_short']:>8} {row['animation']:>8} {row['gzip']:>8} {row['error_mm']:>7.3f} "
                    f"{row['seconds']:>6.2f} {row['web_animation']:>9} {row['web_gzip']:>9}"
                )


if __name__ == "__main__":
    main()
