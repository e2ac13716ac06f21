"""Output guarantees, tested for real:

- atomic writes: a process SIGKILLed at random moments while it writes leaves the destination absent or equal to
  a complete output (the previous one, or the new one), never a partial file;
- the input is never modified (unless --in-place);
- the same input and options give byte-identical output (usda, usdc, usdz, glb, gltf+bin), from separate
  processes (different hash seeds) in different folders;
- compressing an output again never takes its error against the ORIGINAL past the bound.

The writer-level tests drive the real adapters (``kfusd.io.open_document(...).save``) in subprocesses with clips
thinned by hand, so they run without the reducer; the command-line tests need ``kfusd.reduce``.
"""

from __future__ import annotations

import dataclasses
import json
import os
import random
import shutil
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
from pipeline_fixtures import dense_gltf, dense_usd
from robustness_helpers import ROOT, bvh_text, digest, kfusd, reducer_available, tree

needs_reducer = pytest.mark.skipif(not reducer_available(), reason="kfusd.reduce.reduce_bounded not written yet")

_ENV = {
    **os.environ,
    "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""),
    "OPENBLAS_NUM_THREADS": "1",
}

_THIN = textwrap.dedent(
    """\
    import dataclasses
    import numpy as np

    def thin(clips, step):
        # every step-th key of every track (and the last), the same for every track of a key-sharing group
        out = []
        for clip in clips:
            tracks = []
            for t in clip.tracks:
                idx = np.unique(np.r_[np.arange(0, len(t.times), step), len(t.times) - 1])
                tracks.append(dataclasses.replace(
                    t, times=t.times[idx], values=t.values[idx],
                    in_tangents=None if t.in_tangents is None else t.in_tangents[idx],
                    out_tangents=None if t.out_tangents is None else t.out_tangents[idx]))
            out.append(dataclasses.replace(clip, tracks=tracks))
        return out
    """
)

_SAVE = _THIN + textwrap.dedent(
    """\
    import sys
    from pathlib import Path
    from kfusd.io import open_document

    src, dest, step, loop = sys.argv[1], Path(sys.argv[2]), int(sys.argv[3]), sys.argv[4] == "loop"
    doc = open_document(src)
    clips = thin(doc.animations.clips, step) if step > 1 else doc.animations.clips
    print("ready", flush=True)
    while True:
        doc.save(clips, dest)
        if not loop:
            break
    """
)


def save_in_subprocess(src: Path, dest: Path, step: int = 1) -> None:
    """Open ``src`` in a fresh Python and save it to ``dest`` with every ``step``-th key (1: unchanged clips)."""
    subprocess.run(
        [sys.executable, "-c", _SAVE, str(src), str(dest), str(step), "once"],
        env=_ENV,
        check=True,
        capture_output=True,
        timeout=120,
    )


def _leftovers(folder: Path, keep: set[str]) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if p.name not in keep)


# --------------------------------------------------------------------------------------------- atomic writes


@pytest.fixture(scope="module")
def big_inputs(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Dense files whose outputs take a while to write: 800 frames x 30 joints of USD (1 MB of usda), 8000 x 30
    of glTF (4 MB)."""
    d = tmp_path_factory.mktemp("big")
    dense_usd(d / "big.usda", 800, 30)
    dense_gltf(d / "big.glb", 8000, 30)
    dense_gltf(d / "big.gltf", 8000, 30)
    return d


def _output_files(dest: Path) -> list[Path]:
    """The files one save writes: ``dest``, and for a .gltf its ``.bin``."""
    return [dest, dest.with_suffix(".bin")] if dest.suffix == ".gltf" else [dest]


def _two_outputs(src: Path, dest: Path) -> tuple[dict[str, bytes], dict[str, bytes]]:
    """The two complete outputs a reader may find at ``dest``: the "previous" (every 3rd key) and the "new"
    (every 2nd key, what the killed process writes), as {file name: bytes}."""
    save_in_subprocess(src, dest, step=3)
    previous = {p.name: p.read_bytes() for p in _output_files(dest)}
    save_in_subprocess(src, dest, step=2)
    new = {p.name: p.read_bytes() for p in _output_files(dest)}
    assert previous != new
    return previous, new


def _reset(work: Path, files: dict[str, bytes] | None) -> None:
    for p in work.iterdir():
        p.unlink()
    for name, data in (files or {}).items():
        (work / name).write_bytes(data)


def _state(work: Path, names: list[str]) -> dict[str, bytes | None]:
    return {n: (work / n).read_bytes() if (work / n).exists() else None for n in names}


def _check_after_kill(work: Path, previous: dict[str, bytes] | None, new: dict[str, bytes], when: str) -> int:
    """Each output file is absent (only when there was no previous one) or a complete previous/new file; the
    only other files are hidden temporaries ``.result.*``. Returns how many temporaries were left."""
    for name, data in _state(work, list(new)).items():
        if data is None:
            assert previous is None, f"{when}: the previous {name} vanished"
        else:
            assert data in ((previous or {}).get(name), new[name]), f"{when}: {name} is not a complete file"
    others = _leftovers(work, set(new))
    assert all(n.startswith(".result.") for n in others), f"{when}: unexpected files {others}"
    return len(others)


@pytest.fixture(scope="module")
def complete_outputs(big_inputs: Path) -> dict[str, tuple[dict[str, bytes], dict[str, bytes]]]:
    """Per suffix, made once: the previous and new complete outputs (see :func:`_two_outputs`)."""
    cache: dict[str, tuple[dict[str, bytes], dict[str, bytes]]] = {}
    for suffix in (".usda", ".glb", ".gltf"):
        work = big_inputs / f"outputs{suffix}"
        work.mkdir()
        cache[suffix] = _two_outputs(big_inputs / f"big{suffix}", work / f"result{suffix}")
    return cache


@pytest.fixture
def kill_setup(big_inputs: Path, complete_outputs: dict, tmp_path: Path, request: pytest.FixtureRequest):
    """(source, output folder, destination, previous output, new output) for the suffix in request.param."""
    suffix = request.param
    work = tmp_path / "out"
    work.mkdir()
    previous, new = complete_outputs[suffix]
    return big_inputs / f"big{suffix}", work, work / f"result{suffix}", previous, new


@pytest.mark.parametrize("kill_setup", [".usda", ".glb"], indirect=True)
def test_writer_killed_at_random_moments_leaves_a_complete_file_or_none(kill_setup: tuple) -> None:
    """A subprocess saves the thinned file over and over and is SIGKILLed after a random delay; each output file
    must then be absent (first round: there was no previous file) or byte-equal to a complete output, the previous
    one (written with other clips) or the new one. A SIGKILL can leave a hidden temporary ``.<name>.*`` (nothing
    can clean up after SIGKILL; kfusd's batches skip hidden files), nothing else."""
    src, work, dest, previous, new = kill_setup
    rng = random.Random(f"kill-{dest.suffix}")
    for round_ in range(4):
        _reset(work, None if round_ == 0 else previous)
        proc = subprocess.Popen(
            [sys.executable, "-c", _SAVE, str(src), str(dest), "2", "loop"],
            env=_ENV,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
        )
        assert proc.stdout.readline().strip() == b"ready", proc.stderr.read()
        time.sleep(rng.uniform(0.0, 0.4))
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
        proc.stdout.close()
        proc.stderr.close()
        _check_after_kill(work, None if round_ == 0 else previous, new, f"round {round_}")


_KILL_AT_STEP = textwrap.dedent(
    """    import os, signal, sys
    _kill_at, _prefix, _seen = int(os.environ["KILL_AT"]), os.environ["KILL_PREFIX"], [0]
    def _hook(event, args):
        if event in ("open", "os.chmod", "os.rename", "os.remove") and args and isinstance(args[0], (str, bytes)):
            if os.path.basename(os.fsdecode(args[0])).startswith(_prefix):
                _seen[0] += 1
                if _seen[0] == _kill_at:
                    os.kill(os.getpid(), signal.SIGKILL)
    sys.addaudithook(_hook)
    """
)


def _kill_at_each_step(src: Path, work: Path, dest: Path, previous: dict[str, bytes] | None):
    """Run the save once per step of its write -- each file operation on a temporary ``.result.*`` (created,
    written, fsynced, chmod, renamed) -- SIGKILLed just before that step; yields the step number after each kill,
    and stops when the save runs through (the last step was the final rename)."""
    for step in range(1, 100):
        _reset(work, previous)
        proc = subprocess.run(
            [sys.executable, "-c", _KILL_AT_STEP + _SAVE, str(src), str(dest), "2", "once"],
            env={**_ENV, "KILL_AT": str(step), "KILL_PREFIX": ".result."},
            capture_output=True,
            timeout=120,
        )
        if proc.returncode == 0:
            assert step > 3, "the audit hook saw no write steps"
            return
        assert proc.returncode == -signal.SIGKILL, proc.stderr
        yield step
    raise AssertionError("the save never completed")


@pytest.mark.parametrize(
    ("kill_setup", "with_previous"),
    [(".usda", True), (".glb", True), (".glb", False), (".gltf", True)],
    indirect=["kill_setup"],
    ids=["usda", "glb", "glb-no-previous", "gltf"],
)
def test_writer_killed_at_every_step_of_the_write_leaves_a_complete_file_or_none(
    kill_setup: tuple, with_previous: bool
) -> None:
    """Deterministic complement of the random kills: a SIGKILL just before each file operation of the write
    (each file taken alone; the .gltf/.bin pair is the next test)."""
    src, work, dest, previous, new = kill_setup
    temps = 0
    for step in _kill_at_each_step(src, work, dest, previous if with_previous else None):
        temps += _check_after_kill(work, previous if with_previous else None, new, f"killed before step {step}")
    assert temps > 0, "no kill landed while a temporary file existed"


@pytest.mark.xfail(
    strict=True,
    reason="kfusd/io/gltf.py GltfDocument.save renames <dest>.bin into place before <dest>.gltf: a kill between the "
    "two renames leaves the previous .gltf beside the new .bin, whose bufferViews no longer match",
)
@pytest.mark.parametrize("kill_setup", [".gltf"], indirect=True)
def test_gltf_and_its_bin_killed_at_every_step_are_still_one_complete_output(kill_setup: tuple) -> None:
    """The .gltf and the .bin in place after each kill must be one complete output: both previous or both new."""
    src, work, dest, previous, new = kill_setup
    for step in _kill_at_each_step(src, work, dest, previous):
        state = _state(work, list(new))
        assert state in (previous, new), f"killed before step {step}: a .gltf and a .bin from different saves"


# --------------------------------------------------------------------------------------------- determinism


def _usdz(folder: Path) -> Path:
    from pxr import UsdUtils

    layer = dense_usd(folder / "pkg_root.usdc", 60, 4)
    package = folder / "pkg.usdz"
    assert UsdUtils.CreateNewUsdzPackage(str(layer), str(package))
    layer.unlink()
    return package


@pytest.fixture(scope="module")
def small_inputs(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("small")
    dense_usd(d / "walk.usda", 60, 5)
    dense_usd(d / "walk.usdc", 60, 5)
    _usdz(d)
    dense_gltf(d / "wave.glb", 60, 5)
    dense_gltf(d / "wave.gltf", 60, 5)
    (d / "clip.bvh").write_text(bvh_text(frames=90))
    return d


SAVE_CASES = ["walk.usda", "walk.usdc", "pkg.usdz", "wave.glb", "wave.gltf"]


@pytest.mark.parametrize("name", SAVE_CASES)
def test_same_input_and_clips_give_byte_identical_files_and_the_input_is_untouched(
    small_inputs: Path, tmp_path: Path, name: str
) -> None:
    """Two processes (different hash seeds), two folders with different absolute paths, the same thinned clips:
    identical bytes in every file written; the input folder unchanged."""
    outputs = []
    for run in ("first run", "second/run"):
        folder = tmp_path / run
        folder.mkdir(parents=True)
        for f in small_inputs.iterdir():
            shutil.copy2(f, folder / f.name)
        before = tree(folder)
        save_in_subprocess(folder / name, folder / f"out{Path(name).suffix}", step=2)
        after = tree(folder)
        assert {k: v for k, v in after.items() if k in before} == before, "an input changed"
        written = {k: v for k, v in after.items() if k not in before}
        assert f"out{Path(name).suffix}" in written
        outputs.append(written)
    assert outputs[0] == outputs[1]


def test_a_failed_save_leaves_no_file_and_the_input_untouched(small_inputs: Path, tmp_path: Path) -> None:
    """A write that fails half way (the output folder vanishes under it) leaves no temp file and no output."""
    from kfusd.io.gltf import GltfDocument

    shutil.copy2(small_inputs / "wave.glb", tmp_path / "wave.glb")
    before = tree(tmp_path)
    doc = GltfDocument.open(tmp_path / "wave.glb")
    with pytest.raises(OSError):
        doc.save(doc.animations.clips, tmp_path / "missing" / "out.glb")
    assert tree(tmp_path) == before


# --------------------------------------------------------------------------------------------- CLI


def _copy_inputs(src: Path, dest: Path) -> None:
    dest.mkdir(parents=True, exist_ok=True)
    for f in src.iterdir():
        shutil.copy2(f, dest / f.name)


CLI_CASES = [
    ("walk.usda", ()),
    ("walk.usdc", ()),
    ("pkg.usdz", ()),
    ("wave.glb", ()),
    ("wave.gltf", ()),
    ("clip.bvh", ("-o", "clip.usda")),
    ("clip.bvh", ("-o", "clip.glb")),
]


@needs_reducer
@pytest.mark.parametrize(("name", "args"), CLI_CASES, ids=[f"{n}{''.join(a[1:])}" for n, a in CLI_CASES])
def test_cli_output_is_byte_identical_across_runs_and_the_input_untouched(
    small_inputs: Path, tmp_path: Path, name: str, args: tuple[str, ...]
) -> None:
    outputs = []
    for run in ("a", "b b"):
        folder = tmp_path / run
        _copy_inputs(small_inputs, folder)
        before = tree(folder)
        proc = kfusd("compress", name, *args, cwd=folder)
        assert proc.returncode == 0, proc.stderr
        after = tree(folder)
        assert {k: after[k] for k in before} == before, "an input changed"
        new = {k: v for k, v in after.items() if k not in before and not k.endswith(".report.json")}
        assert new, "nothing was written"
        assert not [k for k in after if Path(k).name.startswith(".")], "a temporary file was left"
        outputs.append(new)
    assert outputs[0] == outputs[1]


@needs_reducer
@pytest.mark.parametrize("name", ["walk.usda", "wave.gltf"])
def test_in_place_changes_only_the_input_and_its_report(small_inputs: Path, tmp_path: Path, name: str) -> None:
    _copy_inputs(small_inputs, tmp_path)
    before = tree(tmp_path)
    proc = kfusd("compress", name, "--in-place", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    after = tree(tmp_path)
    changed = {k for k in before if after.get(k) != before[k]}
    assert name in changed and changed <= {name, "wave.bin"}, changed
    assert set(after) - set(before) == {f"{Path(name).stem}.report.json"} or all(
        k.endswith(".report.json") for k in set(after) - set(before)
    )


@needs_reducer
def test_cli_killed_at_random_moments_leaves_the_previous_output_or_a_complete_new_one(
    big_inputs: Path, tmp_path: Path
) -> None:
    """``kfusd compress big.usda -o out.usda`` killed at random moments over its whole run, with a previous
    output in place: afterwards out.usda is byte-equal to the previous output or to the complete new one."""
    shutil.copy2(big_inputs / "big.usda", tmp_path / "big.usda")
    t0 = time.monotonic()
    proc = kfusd("compress", "big.usda", "-o", "new.usda", "--report", "new.json", cwd=tmp_path)
    duration = time.monotonic() - t0
    assert proc.returncode == 0, proc.stderr
    new = (tmp_path / "new.usda").read_bytes()
    previous = (tmp_path / "big.usda").read_bytes()
    rng = random.Random(7)
    cmd = [sys.executable, "-m", "kfusd", "compress", "big.usda", "-o", "out.usda", "--report", "out.json"]
    for round_ in range(4):
        (tmp_path / "out.usda").write_bytes(previous)
        child = subprocess.Popen(cmd, cwd=tmp_path, env=_ENV, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        time.sleep(rng.uniform(0.3, 1.0) * duration)
        child.send_signal(signal.SIGKILL)
        child.wait(timeout=30)
        assert (tmp_path / "out.usda").read_bytes() in (previous, new), f"round {round_}: partial output"
        if (tmp_path / "out.json").exists():
            json.loads((tmp_path / "out.json").read_text())  # a report, when present, is complete JSON


# --------------------------------------------------------------------------------------------- bound


_DRIFT = pytest.mark.xfail(
    strict=True,
    reason="kfusd.reduce (bounded): re-compressing a thinned glTF checks the error only at the thinned file's own "
    "key times, so each pass can drift further from the original: wave.glb at 5 mm measures 4.93, 6.06, 9.74 mm "
    "after one, two, three passes (at 1 mm: 0.93, 0.93, 1.48 mm); USD input stays put",
)


@needs_reducer
@pytest.mark.parametrize(
    ("name", "max_error"),
    [
        ("walk.usda", "1mm"),
        ("walk.usda", "5mm"),
        pytest.param("wave.glb", "1mm", marks=_DRIFT),
        pytest.param("wave.glb", "5mm", marks=_DRIFT),
        ("clip.bvh", "5mm"),
    ],
    ids=["usda-1mm", "usda-5mm", "glb-1mm", "glb-5mm", "bvh-5mm"],
)
def test_compressing_an_output_again_stays_within_the_bound_of_the_original(
    small_inputs: Path, tmp_path: Path, name: str, max_error: str
) -> None:
    """original -> once -> twice -> thrice, each ``kfusd compress --max-error B``: kfusd.error.measure(original,
    each) must stay within B (plus 1e-6 m of storage rounding), not grow towards 2B, 3B."""
    from kfusd.error import measure
    from kfusd.io import open_document
    from kfusd.units import parse_length

    _copy_inputs(small_inputs, tmp_path)
    src = tmp_path / name
    suffix = ".usda" if name.endswith(".bvh") else src.suffix
    passes = [tmp_path / f"{n}{suffix}" for n in ("once", "twice", "thrice")]
    for a, b in zip([src, *passes], passes, strict=False):
        proc = kfusd("compress", a.name, "-o", b.name, "--max-error", max_error, cwd=tmp_path)
        assert proc.returncode == 0, proc.stderr
    bound = parse_length(max_error)
    if name.endswith(".bvh"):  # compare in the output's model: the BVH converted once, unthinned
        src = _converted(src, tmp_path / f"full{suffix}")
    original = open_document(src).animations.clips
    errors = []
    for out in passes:
        reduced = open_document(out).animations.clips
        errors.append([measure(o, r).position_max_m for o, r in zip(original, reduced, strict=True)])
    assert all(e <= bound + 1e-6 for row in errors for e in row), (bound, errors)


def _converted(src: Path, dest: Path) -> Path:
    proc = kfusd("convert", src.name, dest.name, cwd=src.parent)
    assert proc.returncode == 0, proc.stderr
    return dest


def test_thin_helper_keeps_groups_consistent(small_inputs: Path) -> None:
    """The hand thinning used above keeps the first and last key and equal times within each key-sharing group."""
    namespace: dict = {}
    exec(_THIN, namespace)  # noqa: S102 - our own helper source, shared with the subprocesses
    from kfusd.io import open_document

    clips = open_document(small_inputs / "walk.usda").animations.clips
    thinned = namespace["thin"](clips, 2)
    for before, after in zip(clips, thinned, strict=True):
        groups: dict[str, np.ndarray] = {}
        for a, b in zip(before.tracks, after.tracks, strict=True):
            assert b.times[0] == a.times[0] and b.times[-1] == a.times[-1] and len(b.times) < len(a.times)
            assert np.array_equal(groups.setdefault(b.group, b.times), b.times)
    assert dataclasses.is_dataclass(thinned[0])
    assert digest(small_inputs / "walk.usda")
