"""Mutation fuzzing of the glTF and BVH readers (hypothesis), and the regression inputs it found.

The property: any bytes given to a reader are either read (and, for glTF, written back unchanged without an
error) or refused with :class:`kfusd.errors.InputError`. Any other exception -- IndexError, KeyError,
struct.error, ValueError, MemoryError, numpy errors -- is a failure.

Seeds are small real files: those generated here (every glTF accessor encoding from tests/builders/gltf.py, a
two-node clip, a BVH) and the ones in samples/. Mutations are byte-level (flip a bit, overwrite, insert or delete
bytes, truncate, duplicate a span) and structure-aware (replace a JSON value in the glTF document, or a token of
the BVH, with a hostile one), so that the fuzzer gets past the JSON and the BVH keywords into the readers' logic.

Budget: derandomized (same examples every run, for CI) with ``KFUSD_FUZZ_EXAMPLES`` examples per test (default
150; the whole module stays under a minute on one core). For a deeper local hunt:
``KFUSD_FUZZ_EXAMPLES=20000 KFUSD_FUZZ_RANDOM=1 python -m pytest tests/test_fuzz.py``. Every failure found becomes
a file in tests/regressions/ (the minimized input), checked by :func:`test_regression_inputs`.
"""

from __future__ import annotations

import atexit
import base64
import json
import os
import shutil
import struct
import tempfile
import warnings
from functools import lru_cache
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from robustness_helpers import bvh_text, glb_bytes, small_gltf_doc

from kfusd.errors import InputError

ROOT = Path(__file__).resolve().parents[1]
REGRESSIONS = Path(__file__).resolve().parent / "regressions"
EXAMPLES = int(os.environ.get("KFUSD_FUZZ_EXAMPLES", "150"))

FUZZ = settings(
    max_examples=EXAMPLES,
    derandomize=os.environ.get("KFUSD_FUZZ_RANDOM") != "1",
    deadline=None,
    database=None,
    print_blob=True,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large, HealthCheck.large_base_example],
)

_WORK = Path(tempfile.mkdtemp(prefix="kfusd-fuzz-"))
atexit.register(shutil.rmtree, _WORK, ignore_errors=True)


# --------------------------------------------------------------------------------------------- seeds


@lru_cache(maxsize=1)
def gltf_seeds() -> tuple[bytes, ...]:
    """GLB seeds: the every-encoding scene of tests/builders/gltf.py, the two-node clip, and samples/*.glb
    (only small ones, so one example stays fast)."""
    from builders.gltf import build_scene

    builder, _ = build_scene()
    doc, blob = small_gltf_doc()
    seeds = [builder.glb(), glb_bytes(doc, blob)]
    seeds += [p.read_bytes() for p in sorted((ROOT / "samples").glob("*.glb")) if p.stat().st_size < 200_000]
    return tuple(seeds)


@lru_cache(maxsize=1)
def gltf_json_seeds() -> tuple[tuple[dict, bytes], ...]:
    """(JSON document, binary buffer) pairs for structure-aware mutation."""
    from builders.gltf import build_scene

    builder, _ = build_scene()
    doc, blob = small_gltf_doc()
    scene = json.loads(json.dumps(builder.doc))
    return ((scene, bytes(builder.bin)), (doc, bytes(blob)))


@lru_cache(maxsize=1)
def bvh_seeds() -> tuple[bytes, ...]:
    seeds = [bvh_text(frames=6).encode(), bvh_text(frames=2, seed=3).encode()]
    for p in sorted((ROOT / "samples").glob("*.bvh")):
        text = p.read_bytes()
        head, sep, motion = text.partition(b"MOTION")
        if sep:  # keep the real hierarchy, cut the motion to 5 frames so one example stays fast
            lines = motion.split(b"\n")
            frames = [ln for ln in lines[3:] if ln.strip()][:5]
            seeds.append(head + sep + b"\nFrames: 5\nFrame Time: 0.0083333\n" + b"\n".join(frames) + b"\n")
    return tuple(seeds)


# --------------------------------------------------------------------------------------------- mutations

_position = st.floats(0.0, 1.0, exclude_max=True)
_byte_op = st.one_of(
    st.tuples(st.just("flip"), _position, st.integers(0, 7)),
    st.tuples(st.just("set"), _position, st.integers(0, 255)),
    st.tuples(st.just("insert"), _position, st.binary(min_size=1, max_size=8)),
    st.tuples(st.just("delete"), _position, st.integers(1, 64)),
    st.tuples(st.just("truncate"), _position, st.just(0)),
    st.tuples(st.just("duplicate"), _position, st.integers(1, 64)),
)

_same_length_op = st.one_of(
    st.tuples(st.just("flip"), _position, st.integers(0, 7)),
    st.tuples(st.just("set"), _position, st.sampled_from([0x00, 0x7F, 0x80, 0xFF, 0xC0, 0x3F])),
)


def mutate_bytes(data: bytes, ops: list[tuple]) -> bytes:
    """Apply byte operations whose positions are fractions of the current length."""
    buf = bytearray(data)
    for op, where, arg in ops:
        if not buf and op != "insert":
            continue
        i = int(where * len(buf))
        if op == "flip":
            buf[i] ^= 1 << arg
        elif op == "set":
            buf[i] = arg
        elif op == "insert":
            buf[i:i] = arg
        elif op == "delete":
            del buf[i : i + arg]
        elif op == "truncate":
            del buf[i:]
        elif op == "duplicate":
            buf[i:i] = buf[i : i + arg]
    return bytes(buf)


_HOSTILE_JSON = st.one_of(
    st.sampled_from([None, True, False, 0, -1, 1, 2, 3, 7, 255, 2**31, 2**32 + 4, -(2**31), 2**63, 1e308, -0.0, 0.5]),
    st.sampled_from(["", "SCALAR", "VEC4", "MAT4", "LINEAR", "STEP", "CUBICSPLINE", "rotation", "weights", "x"]),
    st.sampled_from(["../x.bin", "/etc/passwd", "data:application/octet-stream;base64,AAAA", "http://127.0.0.1/"]),
    st.sampled_from([5120, 5121, 5122, 5123, 5125, 5126, 5124]),
    st.lists(st.integers(-2, 8), max_size=5),
    st.dictionaries(st.sampled_from(["bufferView", "count", "byteOffset", "node", "path"]), st.integers(-1, 9)),
    st.lists(st.floats(allow_nan=False, allow_infinity=False, width=32), min_size=3, max_size=16),
)


def _json_slots(obj: object, out: list[tuple[object, object]]) -> list[tuple[object, object]]:
    """Every (container, key or index) in a JSON tree, depth first."""
    if isinstance(obj, dict):
        for k in obj:
            out.append((obj, k))
            _json_slots(obj[k], out)
    elif isinstance(obj, list):
        for i in range(len(obj)):
            out.append((obj, i))
            _json_slots(obj[i], out)
    return out


@st.composite
def mutated_gltf(draw: st.DrawFn) -> tuple[str, bytes]:
    """(suffix, file bytes): a GLB with byte damage, or a glTF (GLB, or .gltf with a data URI) whose JSON had a
    few values replaced, keys deleted or arrays emptied."""
    if draw(st.booleans()):
        seed = draw(st.sampled_from(gltf_seeds()))
        return ".glb", mutate_bytes(seed, draw(st.lists(_byte_op, min_size=1, max_size=4)))
    doc, blob = draw(st.sampled_from(gltf_json_seeds()))
    doc = json.loads(json.dumps(doc))
    blob_only = draw(st.booleans())
    for _ in range(0 if blob_only else draw(st.integers(1, 3))):
        slots = _json_slots(doc, [])
        container, key = slots[draw(st.integers(0, len(slots) - 1))]
        action = draw(st.sampled_from(["replace", "replace", "replace", "delete"]))
        if action == "delete" and isinstance(container, dict):
            del container[key]
        else:
            container[key] = draw(_HOSTILE_JSON)
    if blob_only:  # the container stays valid: damaged key times and values reach the sampler checks
        blob = mutate_bytes(blob, draw(st.lists(_same_length_op, min_size=1, max_size=6)))
    elif draw(st.booleans()):
        blob = mutate_bytes(blob, draw(st.lists(_byte_op, max_size=2)))
    if draw(st.booleans()):
        return ".glb", glb_bytes(doc, blob)
    doc.setdefault("buffers", [{"byteLength": len(blob)}])
    if isinstance(doc["buffers"], list) and doc["buffers"] and isinstance(doc["buffers"][0], dict):
        doc["buffers"][0].setdefault("uri", "data:application/octet-stream;base64," + base64.b64encode(blob).decode())
    return ".gltf", json.dumps(doc).encode()


_BVH_TOKENS = [
    "",
    "{",
    "}",
    "ROOT",
    "JOINT",
    "End",
    "Site",
    "OFFSET",
    "CHANNELS",
    "MOTION",
    "Frames:",
    "Frame",
    "Time:",
    "0",
    "-1",
    "3",
    "6",
    "99999999999",
    "1e308",
    "-1e308",
    "nan",
    "inf",
    "0x10",
    "1_0",
    "Xrotation",
    "Yposition",
    "\u00e9",
    "\x00",
]


@st.composite
def mutated_bvh(draw: st.DrawFn) -> bytes:
    seed = draw(st.sampled_from(bvh_seeds()))
    if draw(st.booleans()):
        return mutate_bytes(seed, draw(st.lists(_byte_op, min_size=1, max_size=4)))
    tokens = seed.decode("latin-1").split(" ")
    for _ in range(draw(st.integers(1, 4))):
        i = draw(st.integers(0, len(tokens) - 1))
        op = draw(st.sampled_from(["replace", "insert", "delete"]))
        tok = draw(st.sampled_from(_BVH_TOKENS))
        if op == "replace":
            tokens[i] = tok
        elif op == "insert":
            tokens.insert(i, tok)
        elif len(tokens) > 1:
            del tokens[i]
    return " ".join(tokens).encode("latin-1", "replace")


# --------------------------------------------------------------------------------------------- the property


def _write(suffix: str, data: bytes) -> Path:
    folder = Path(tempfile.mkdtemp(dir=_WORK))
    path = folder / f"input{suffix}"
    path.write_bytes(data)
    return path


def read_gltf_or_refuse(path: Path) -> None:
    """Open; when the reader accepts the file, also write it back with its clips unchanged (the writer must cope
    with whatever the reader accepted)."""
    from kfusd.io.gltf import GltfDocument

    try:
        doc = GltfDocument.open(path)
    except InputError:
        return
    doc.save(doc.animations.clips, path.with_name("output" + path.suffix))


def read_usd_or_refuse(path: Path) -> None:
    from kfusd.io.usd import UsdDocument

    try:
        UsdDocument.open(path)
    except InputError:
        return


def read_bvh_or_refuse(path: Path) -> None:
    from kfusd.io.bvh import read_bvh

    try:
        read_bvh(path)
    except InputError:
        return


@FUZZ
@given(mutated_gltf())
def test_gltf_reader_reads_or_refuses_mutated_files(case: tuple[str, bytes]) -> None:
    suffix, data = case
    path = _write(suffix, data)
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)  # numpy overflow/invalid inside a reader is a bug too
        read_gltf_or_refuse(path)
    assert path.read_bytes() == data


@FUZZ
@given(mutated_bvh())
def test_bvh_reader_reads_or_refuses_mutated_files(data: bytes) -> None:
    path = _write(".bvh", data)
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        read_bvh_or_refuse(path)
    assert path.read_bytes() == data


def test_usd_reader_reads_or_refuses_mutated_files(tmp_path: Path) -> None:
    """USD is read by usd-core (C++), which could crash the process, so its mutants go through one real
    ``kfusd compress --dry-run --json`` batch in a subprocess: it must survive, and every file must be read
    (exit 0) or refused in one line (exit 2), never an internal error (exit 3). 40 usda + 40 usdc mutants, fixed
    seed; 240 of them (seed 1) found the non-UTF-8 message crash (tests/regressions/usd-non-utf8-byte.usda)."""
    import random

    from builders.pipeline import dense_usd
    from robustness_helpers import kfusd

    rng = random.Random(int(os.environ.get("KFUSD_FUZZ_USD_SEED", "1")))
    seeds = {s: dense_usd(tmp_path / f"seed{s}", 12, 3).read_bytes() for s in (".usda", ".usdc")}
    names = []
    for i in range(80):
        suffix = (".usda", ".usdc")[i % 2]
        ops = []
        for _ in range(rng.randint(1, 4)):
            kind = rng.choice(["flip", "set", "insert", "delete", "truncate", "duplicate"])
            arg = {"flip": rng.randint(0, 7), "set": rng.randint(0, 255), "truncate": 0}.get(kind)
            if kind == "insert":
                arg = bytes([rng.randint(0, 255)]) * rng.randint(1, 4)
            elif arg is None:
                arg = rng.randint(1, 64)
            ops.append((kind, rng.random(), arg))
        names.append(f"m{i:03d}{suffix}")
        (tmp_path / names[-1]).write_bytes(mutate_bytes(seeds[suffix], ops))
    for s in seeds:
        (tmp_path / f"seed{s}").unlink()
    proc = kfusd("compress", "--dry-run", "--json", "--max-error", "1cm", *names, cwd=tmp_path)
    assert proc.returncode in (0, 2), proc.stderr[-2000:]
    rows = json.loads(proc.stdout)["results"]
    assert len(rows) == len(names)
    crashes = [r["message"] for r in rows if r["exit_code"] not in (0, 2)]
    assert not crashes, crashes[:5]
    assert sum(r["exit_code"] == 2 for r in rows) > len(rows) // 2, "the mutants are too tame"


def test_mutators_change_the_seeds_and_the_seeds_are_valid() -> None:
    """The fuzzers are not idle: every seed is read successfully as it is, and a mutation changes it."""
    from kfusd.io.bvh import read_bvh
    from kfusd.io.gltf import GltfDocument

    for seed in gltf_seeds():
        assert GltfDocument.open(_write(".glb", seed)).animations.clips
    for seed in bvh_seeds():
        assert read_bvh(_write(".bvh", seed)).clips
    seed = gltf_seeds()[0]
    assert mutate_bytes(seed, [("flip", 0.5, 3)]) != seed
    assert len(mutate_bytes(seed, [("truncate", 0.5, 0)])) == len(seed) // 2
    assert len(bvh_seeds()) >= 2 and len(gltf_seeds()) >= 2


# --------------------------------------------------------------------------------------------- regressions


def _regression_files() -> list[Path]:
    suffixes = (".glb", ".gltf", ".bvh", ".usda", ".usdc", ".usdz")
    return sorted(p for p in REGRESSIONS.glob("*") if p.suffix.lower() in suffixes)


@pytest.mark.parametrize("path", _regression_files(), ids=lambda p: p.name)
def test_regression_inputs(path: Path, tmp_path: Path) -> None:
    """Each minimized input a fuzzer (or a user) found to crash a reader: now read or refused with InputError.
    The file's name says what it broke; tests/regressions/README.md says when and what the fix was."""
    copy = tmp_path / path.name
    copy.write_bytes(path.read_bytes())
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        if path.suffix.lower() == ".bvh":
            read_bvh_or_refuse(copy)
        elif path.suffix.lower().startswith(".usd"):
            read_usd_or_refuse(copy)
        else:
            read_gltf_or_refuse(copy)


def test_glb_builder_is_well_formed() -> None:
    """glb_bytes (used by seeds and bad-input tests) writes the header length and 4-byte aligned chunks."""
    doc, blob = small_gltf_doc()
    data = glb_bytes(doc, blob)
    magic, version, length = struct.unpack_from("<4sII", data)
    assert (magic, version, length) == (b"glTF", 2, len(data)) and len(data) % 4 == 0
    assert np.frombuffer(blob[:4], "<f4")[0] == 0.0
