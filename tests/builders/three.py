"""three.js's own figures for the tests: the worst distance between two glTF files as three.js r187 plays them
(``tests/node/three_vertices.mjs compare``: every skinned/morphed vertex and every node, at every key time and
midpoint)."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

VERTICES = Path(__file__).resolve().parents[1] / "node" / "three_vertices.mjs"


def three_worst_m(node_modules: Path, original: Path, other: Path) -> float:
    """three.js's worst vertex or node distance between the two files, metres (every key time and midpoint)."""
    proc = subprocess.run(
        ["node", str(VERTICES), str(node_modules), "compare", str(original), str(other)],
        capture_output=True,
        text=True,
        check=True,
    )
    data = json.loads(proc.stdout)
    return max(data["vertex_max_m"] or 0.0, data["node_max_m"] or 0.0)
