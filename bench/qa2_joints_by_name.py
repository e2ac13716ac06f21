"""QA (session 7): three.js r187's worst skin-joint distance between a source glTF and a file another tool
rewrote (gltfpack merges meshes and renumbers nodes, so tests/node/three_vertices.mjs ``compare``, which pairs
nodes by index, does not apply): joints are paired by name (names that occur once in the final file), animations by
name, at every key time and midpoint of the source (three_vertices.mjs ``dump``).

    python bench/qa2_joints_by_name.py SOURCE.glb FINAL.glb     # -> worst (metres, animation, joint, time s)
"""

from __future__ import annotations

import json
import os
import struct
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
NODE_MODULES = Path(os.environ.get("KFUSD_NODE_MODULES", ROOT / "tools" / "node_modules"))
VERTICES = ROOT / "tests" / "node" / "three_vertices.mjs"


def glb_json(path: Path) -> dict:
    data = path.read_bytes()
    n = struct.unpack("<I", data[12:16])[0]
    return json.loads(data[20 : 20 + n])


def dump(path: Path, times: Path | None = None) -> dict:
    args = ["node", str(VERTICES), str(NODE_MODULES), "dump", str(path)] + ([str(times)] if times else [])
    return json.loads(subprocess.run(args, capture_output=True, text=True, check=True).stdout)


def worst(source: Path, final: Path) -> tuple[float, str | None, str | None, float | None]:
    ds, df = glb_json(source), glb_json(final)
    final_names = [a.get("name") for a in df["animations"]]
    dump_s = dump(source)
    times = {}
    for a in dump_s["animations"]:
        times[str(final_names.index(ds["animations"][a["index"]].get("name")))] = a["times"]
    with tempfile.NamedTemporaryFile("w", suffix=".json", delete=False) as f:
        json.dump(times, f)
    dump_f = dump(final, Path(f.name))
    os.unlink(f.name)
    joints = {ds["nodes"][j].get("name") for s in ds.get("skins", []) for j in s["joints"]}
    best: tuple[float, str | None, str | None, float | None] = (0.0, None, None, None)
    for a in dump_s["animations"]:
        b = next(x for x in dump_f["animations"] if x["name"] == a["name"])
        by_name: dict = {}
        for node, pos in b["nodes"].items():
            by_name.setdefault(df["nodes"][int(node)].get("name"), []).append(pos)
        for node, pos in a["nodes"].items():
            name = ds["nodes"][int(node)].get("name")
            if name not in joints or len(by_name.get(name, [])) != 1:
                continue
            d = np.linalg.norm(np.array(pos) - np.array(by_name[name][0]), axis=1)
            if d.max() > best[0]:
                best = (float(d.max()), a["name"], name, a["times"][int(d.argmax())])
    return best


if __name__ == "__main__":
    print(worst(Path(sys.argv[1]), Path(sys.argv[2])))
