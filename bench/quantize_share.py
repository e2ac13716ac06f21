"""Animation bytes of kfusd's glTF outputs at several shares of the bound left to storage
(:data:`kfusd.options.QUANTIZE_SHARE`, 10% by default; :data:`kfusd.options.MESHOPT_QUANTIZE_SHARE` proposed for
``--meshopt``): the reduction keeps keys within (1 - share) of
``--max-error`` and the writer quantizes within what is left. More share: fewer bits per key but more keys.

Each file and share is compressed in-process (the share patched where :mod:`kfusd.compress` reads it), default and
``--meshopt``; printed per run: kept keys, animation bytes (compressed where meshopt), by kind, the reported error
and the storage deviation the plan measured as three.js plays it. Three.js itself and the validator are
``bench/peers.py``'s job.

    python bench/quantize_share.py [--shares 0.05 0.1 0.2] [--max-error 1mm] FILE.glb ...
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from kfusd import compress as compress_module  # noqa: E402
from kfusd import options as options_module  # noqa: E402
from kfusd.api import compress  # noqa: E402
from kfusd.io.gltf_accessors import animation_bytes, animation_bytes_by_kind  # noqa: E402


def glb_json(path: Path) -> dict:
    data = path.read_bytes()
    n = int.from_bytes(data[12:16], "little")
    return json.loads(data[20 : 20 + n])


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("files", nargs="+", type=Path)
    p.add_argument("--shares", nargs="+", type=float, default=[0.05, 0.1, 0.2])
    p.add_argument("--max-error", default="1mm")
    p.add_argument("--modes", nargs="+", default=["default", "meshopt"])
    args = p.parse_args(argv)
    print(f"{'file':22} {'mode':8} {'share':>5} {'keys':>7} {'anim B':>9}  by kind; error mm, storage mm")
    with tempfile.TemporaryDirectory() as tmp:
        for f in args.files:
            for mode in args.modes:
                for share in args.shares:
                    # where kfusd.compress reads the share: its own name, or kfusd.options.quantize_share()
                    compress_module.QUANTIZE_SHARE = share
                    options_module.QUANTIZE_SHARE = options_module.MESHOPT_QUANTIZE_SHARE = share
                    out = Path(tmp) / f"{f.stem}.{mode}.{share}.glb"
                    rep = compress(f, out, report=False, max_error=args.max_error, meshopt=mode == "meshopt").data
                    doc = glb_json(out)
                    kinds = animation_bytes_by_kind(doc)
                    anims = rep.get("animations") or []
                    keys = sum(a.get("keys_after", 0) for a in anims)
                    err = max((a["error"]["position_mm"]["max"] for a in anims), default=0.0)
                    dev = max(((a.get("storage") or {}).get("deviation_mm") or 0.0 for a in anims), default=0.0)
                    kind_text = " ".join(f"{k[:3]} {v}" for k, v in sorted(kinds.items()))
                    print(f"{f.stem[:22]:22} {mode:8} {share:5.2f} {keys:7} {animation_bytes(doc):9}  {kind_text}; "
                          f"{err:.3f}, {dev:.3f}", flush=True)  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
