"""Layering: data flows one way (format readers -> model -> core -> writers -> report), with no import cycle.

The BVH adapter used to save itself through ``kfusd.convert``, which imported ``kfusd.compress``, which imported
``kfusd.io``: imports inside functions kept that from failing. These tests import every module of the package
first in a fresh interpreter (a cycle breaks only when its modules are entered in one order), and check
statically that the format adapters under ``kfusd/io`` never reach up to ``kfusd.convert`` or ``kfusd.compress``.
"""

from __future__ import annotations

import ast
import json
import random
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGE = ROOT / "kfusd"

UPPER_LAYERS = ("kfusd.convert", "kfusd.compress")
"""What the format adapters under kfusd/io must never import (they sit below both)."""


def module_names() -> list[str]:
    """Every module of the package, from the files (without importing anything)."""
    names = []
    for path in sorted(PACKAGE.rglob("*.py")):
        parts = list(path.relative_to(ROOT).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts.pop()
        if parts[-1] == "__main__":
            continue
        names.append(".".join(parts))
    return names


# Imports each module first in a clean kfusd state (its modules dropped from sys.modules, third-party ones kept
# so that usd-core loads once), then the others in a random order; prints the failures as JSON.
_PROBE = """
import importlib, json, random, sys
names, seed = json.loads(sys.argv[1]), int(sys.argv[2])
rng = random.Random(seed)
failures = []
for first in names:
    for m in [m for m in sys.modules if m == "kfusd" or m.startswith("kfusd.")]:
        del sys.modules[m]
    rest = [m for m in names if m != first]
    rng.shuffle(rest)
    for name in [first] + rest:
        try:
            importlib.import_module(name)
        except ModuleNotFoundError as e:
            if e.name and (e.name == "kfusd" or e.name.startswith("kfusd.")):
                failures.append([first, name, f"{type(e).__name__}: {e}"])
            # an optional third-party package (pyblish, dask...) is not a cycle
        except Exception as e:
            failures.append([first, name, f"{type(e).__name__}: {e}"])
print(json.dumps(failures))
"""


@pytest.mark.parametrize("seed", [0])
def test_every_module_imports_first_in_a_fresh_interpreter(seed):
    names = module_names()
    assert "kfusd.io.bvh" in names and "kfusd.convert" in names and "kfusd.compress" in names
    proc = subprocess.run(
        [sys.executable, "-c", _PROBE, json.dumps(names), str(seed)],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=600,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr
    failures = json.loads(proc.stdout.strip().splitlines()[-1])
    assert failures == [], "\n".join(f"{first} first: import {name}: {err}" for first, name, err in failures)


@pytest.mark.parametrize("first", ["kfusd.io.bvh", "kfusd.io", "kfusd.convert", "kfusd.check", "kfusd.compress"])
def test_the_modules_of_the_old_cycle_import_first_in_a_new_interpreter(first):
    """A truly fresh interpreter per case (no sys.modules surgery): ``python -c "import kfusd.io.bvh"``, then
    every other module in a random order."""
    others = [m for m in module_names() if m != first]
    random.Random(first).shuffle(others)
    code = (
        "import importlib, sys\n"
        f"import {first}\n"
        f"for m in {others!r}:\n"
        "    try:\n"
        "        importlib.import_module(m)\n"
        "    except ModuleNotFoundError as e:\n"
        "        if e.name and e.name.startswith('kfusd'):\n"
        "            raise\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, check=False)
    assert proc.returncode == 0, proc.stderr[-2000:]


def _imported_modules(tree: ast.AST, module: str) -> list[tuple[int, str]]:
    """(line, absolute module name) of every import anywhere in a module (functions included)."""
    package = module if module.endswith("__init__") else module.rsplit(".", 1)[0]
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = package.split(".")
                base = ".".join(parts[: len(parts) - node.level + 1] + ([base] if base else []))
            out.append((node.lineno, base))
            out += [(node.lineno, f"{base}.{a.name}") for a in node.names]
    return out


def test_no_format_adapter_imports_convert_or_compress():
    offences = []
    for path in sorted((PACKAGE / "io").rglob("*.py")):
        module = ".".join(path.relative_to(ROOT).with_suffix("").parts)
        for line, name in _imported_modules(ast.parse(path.read_text(encoding="utf-8")), module):
            if any(name == up or name.startswith(up + ".") for up in UPPER_LAYERS):
                offences.append(f"{path.relative_to(ROOT)}:{line} imports {name}")
    assert offences == []


def test_the_static_check_sees_an_import_inside_a_function():
    """The check above must see imports that hide in functions, relative ones too (it would pass vacuously)."""
    source = "def f():\n    from ..convert import write_usd\n    import kfusd.compress\n"
    found = {name for _, name in _imported_modules(ast.parse(source), "kfusd.io.bvh")}
    assert {"kfusd.convert", "kfusd.convert.write_usd", "kfusd.compress"} <= found


def test_bvh_saving_goes_through_convert_not_the_bvh_adapter(tmp_path):
    """A BVH document does not write itself; the compress flow writes a BVH input's reduction with
    kfusd.convert.save_as (exit-2 usage error for a .bvh output, see test_convert_cli)."""
    from kfusd.errors import UsageError
    from kfusd.io.bvh import BvhDocument

    bvh = tmp_path / "one.bvh"
    bvh.write_text(
        "HIERARCHY\nROOT Hips\n{\n OFFSET 0 0 0\n CHANNELS 3 Zrotation Xrotation Yrotation\n"
        " End Site\n {\n  OFFSET 0 10 0\n }\n}\nMOTION\nFrames: 2\nFrame Time: 0.1\n0 0 0\n10 0 0\n"
    )
    doc = BvhDocument.open(bvh)
    with pytest.raises(UsageError, match="does not write BVH"):
        doc.save(doc.animations.clips, tmp_path / "one.usda")
    assert not (tmp_path / "one.usda").exists()


NO_LOCAL_IMPORTS = ["kfusd/convert", "kfusd/check.py", "kfusd/io/bvh.py"]
"""Modules of the old cycle: every kfusd import they need sits at the top (none hides in a function)."""


def test_the_modules_of_the_old_cycle_import_nothing_inside_functions():
    offences = []
    for entry in NO_LOCAL_IMPORTS:
        base = ROOT / entry
        for path in sorted(base.rglob("*.py")) if base.is_dir() else [base]:
            for fn in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
                if not isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)):
                    continue
                for node in ast.walk(fn):
                    if isinstance(node, ast.Import | ast.ImportFrom):
                        names = [a.name for a in node.names] if isinstance(node, ast.Import) else [node.module or ""]
                        if node.level or any(n.split(".")[0] == "kfusd" for n in names):
                            offences.append(f"{path.relative_to(ROOT)}:{node.lineno} ({fn.name})")
    assert offences == []
