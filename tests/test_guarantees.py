"""Output guarantees, tested for real:

- atomic writes: a process SIGKILLed at random moments while it writes leaves the destination absent or equal to
  a complete output (the previous one, or the new one), never a partial file;
- the input is never modified (unless --in-place);
- the same input and options give byte-identical output (usda, usdc, usdz, glb, gltf+bin), from separate
  processes (different hash seeds) in different folders;
- compressing an output again never takes its error against the ORIGINAL past the bound (outputs record what
  kfusd spent; a later run spends only what is left).

The writer-level tests drive the real adapters (``kfusd.io.open_document(...).save``) in subprocesses with clips
thinned by hand, so they run without the reducer; the command-line tests need ``kfusd.reduce``.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import random
import shutil
import signal
import subprocess
import sys
import textwrap
import time
import urllib.parse
from pathlib import Path

import numpy as np
import pytest
from builders.cli import kfusd_in_process
from builders.pipeline import dense_gltf, dense_usd
from robustness_helpers import ROOT, bvh_text, digest, kfusd, reducer_available, tree

from kfusd.model import Clip, Interpolation, Joint, Kind, Skeleton, Track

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


_SAVE_SERVER = _THIN + textwrap.dedent(
    """\
    import os, signal, sys, time
    from pathlib import Path
    from kfusd.io import open_document

    src, dest, step = sys.argv[1], Path(sys.argv[2]), int(sys.argv[3])
    doc = open_document(src)
    clips = thin(doc.animations.clips, step) if step > 1 else doc.animations.clips
    print("ready", flush=True)

    def kill_at(n, prefix):
        # SIGKILL this process just before its n-th file operation on a file named prefix* (hidden or not)
        seen = [0]
        def hook(event, args):
            if event in ("open", "os.chmod", "os.rename", "os.remove") and args and isinstance(args[0], (str, bytes)):
                if os.path.basename(os.fsdecode(args[0])).lstrip(".").startswith(prefix.lstrip(".")):
                    seen[0] += 1
                    if seen[0] == n:
                        os.kill(os.getpid(), signal.SIGKILL)
        sys.addaudithook(hook)

    for line in sys.stdin:
        command, arg = line.split()
        pid = os.fork()
        if pid == 0:  # the writer: a process of its own, SIGKILLed as a fresh one would be
            try:
                if command == "step":
                    kill_at(int(arg), ".result.")
                    doc.save(clips, dest)
                else:  # "loop": save over and over until killed
                    while True:
                        doc.save(clips, dest)
            except BaseException:
                import traceback
                traceback.print_exc()
                os._exit(1)
            os._exit(0)
        if command == "loop":
            time.sleep(float(arg))
            os.kill(pid, signal.SIGKILL)
        _, status = os.waitpid(pid, 0)
        print(os.waitstatus_to_exitcode(status), flush=True)
    """
)
"""A save server: opens ``src`` once (imports, reading and thinning paid once), then per command on stdin forks a
writer process that saves the thinned clips to ``dest``: ``step N`` (SIGKILLed just before its N-th file operation
on a ``.result.*`` temporary: created, written, fsynced, chmod, renamed) or ``loop SECONDS`` (saving over and over,
SIGKILLed after SECONDS); answers each with the writer's exit status as ``subprocess`` gives it (-9: killed)."""


class SaveServer:
    """:data:`_SAVE_SERVER` in a subprocess (a context manager); :meth:`run` sends one command."""

    def __init__(self, src: Path, dest: Path, step: int) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, "-c", _SAVE_SERVER, str(src), str(dest), str(step)],
            env=_ENV,
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        assert self.proc.stdout.readline().strip() == "ready", self.proc.stderr.read()

    def run(self, command: str, arg: float) -> int:
        self.proc.stdin.write(f"{command} {arg}\n")
        self.proc.stdin.flush()
        answer = self.proc.stdout.readline().strip()
        assert answer, self.proc.stderr.read()
        return int(answer)

    def __enter__(self) -> SaveServer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.proc.stdin.close()
        self.proc.wait(timeout=60)
        err = self.proc.stderr.read()
        self.proc.stdout.close()
        self.proc.stderr.close()
        assert self.proc.returncode == 0, err


def save_here(src: Path, dest: Path, step: int = 1) -> None:
    """:func:`save_in_subprocess` in this process (the same helper source, :data:`_THIN`)."""
    from kfusd.io import open_document

    namespace: dict = {}
    exec(_THIN, namespace)  # noqa: S102 - our own helper source, shared with the subprocesses
    doc = open_document(src)
    doc.save(namespace["thin"](doc.animations.clips, step) if step > 1 else doc.animations.clips, dest)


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
    (every 2nd key, what the killed process writes), as {file name: bytes}. Saved in this process: the killed
    writers are other processes, so a kill's complete file equals these only if saves are deterministic across
    processes too."""
    save_here(src, dest, step=3)
    previous = {p.name: p.read_bytes() for p in _output_files(dest)}
    save_here(src, dest, step=2)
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


def _gltf_pair(work: Path) -> tuple[bytes, bytes | None] | None:
    """The .gltf in place, as it would read naming ``result.bin``, and the bytes of the .bin it actually names
    (None: missing); None without a .gltf. A save over a previous .gltf goes through a hidden buffer
    ``.result.gltf.<hash>.bin`` (kfusd.io.gltf.write_gltf_pair), which a kill can leave named by the new .gltf."""
    from kfusd.io.gltf_write import to_json

    if not (work / "result.gltf").exists():
        return None
    doc = json.loads((work / "result.gltf").read_text())
    target = work / urllib.parse.unquote(doc["buffers"][0]["uri"])
    doc["buffers"][0]["uri"] = "result.bin"
    return to_json(doc), target.read_bytes() if target.exists() else None


def _check_after_kill(work: Path, previous: dict[str, bytes] | None, new: dict[str, bytes], when: str) -> int:
    """Each output file is absent (only when there was no previous one) or a complete previous/new file (a
    .gltf: naming its buffer by its own name or the hidden one); the only other files are hidden temporaries
    ``.result.*``. Returns how many temporaries were left."""
    pair = _gltf_pair(work)
    if pair is not None:  # and the .bin it names is of the same save
        complete = [(p["result.gltf"], p["result.bin"]) for p in (previous, new) if p is not None]
        assert pair in complete, f"{when}: the .gltf and the .bin it names are from different saves"
    for name, data in _state(work, list(new)).items():
        if name == "result.gltf" and data is not None:
            data = pair[0]
        if data is None:
            assert previous is None, f"{when}: the previous {name} vanished"
        else:
            assert data in ((previous or {}).get(name), new[name]), f"{when}: {name} is not a complete file"
    others = _leftovers(work, set(new))
    hidden = [n for n in others if n.startswith(".") and n.lstrip(".").startswith("result.")]
    assert hidden == others, f"{when}: unexpected files {others}"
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


@pytest.mark.parametrize("kill_setup", [".usda", ".glb", ".gltf"], indirect=True)
def test_writer_killed_at_random_moments_leaves_a_complete_file_or_none(kill_setup: tuple) -> None:
    """A subprocess saves the thinned file over and over and is SIGKILLed after a random delay; each output file
    must then be absent (first round: there was no previous file) or byte-equal to a complete output, the previous
    one (written with other clips) or the new one. A SIGKILL can leave a hidden temporary ``.<name>.*`` (nothing
    can clean up after SIGKILL; kfusd's batches skip hidden files), nothing else."""
    src, work, dest, previous, new = kill_setup
    rng = random.Random(f"kill-{dest.suffix}")
    with SaveServer(src, dest, 2) as server:
        for round_ in range(4):
            _reset(work, None if round_ == 0 else previous)
            assert server.run("loop", rng.uniform(0.0, 0.4)) == -signal.SIGKILL
            _check_after_kill(work, None if round_ == 0 else previous, new, f"round {round_}")


def _kill_at_each_step(src: Path, work: Path, dest: Path, previous: dict[str, bytes] | None):
    """Run the save once per step of its write -- each file operation on a temporary ``.result.*`` (created,
    written, fsynced, chmod, renamed) -- SIGKILLed just before that step; yields the step number after each kill,
    and stops when the save runs through (the last step was the final rename). Each save is a writer process
    forked by one :class:`SaveServer`."""
    with SaveServer(src, dest, 2) as server:
        for step in range(1, 100):
            _reset(work, previous)
            code = server.run("step", step)
            if code == 0:
                assert step > 3, "the audit hook saw no write steps"
                return
            assert code == -signal.SIGKILL, code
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


@pytest.mark.parametrize("kill_setup", [".gltf"], indirect=True)
def test_gltf_and_its_bin_killed_at_every_step_are_still_one_complete_output(kill_setup: tuple) -> None:
    """The .gltf in place after each kill and the .bin it names must be one complete output: both previous or
    both new. (Before kfusd.io.gltf.write_gltf_pair, a kill between the .bin and the .gltf renames left the
    previous .gltf beside the new .bin.) Once the save has run through, only result.gltf and result.bin remain."""
    src, work, dest, previous, new = kill_setup
    pairs = [(previous["result.gltf"], previous["result.bin"]), (new["result.gltf"], new["result.bin"])]
    named_hidden = 0
    for step in _kill_at_each_step(src, work, dest, previous):
        assert _gltf_pair(work) in pairs, f"killed before step {step}: a .gltf and a .bin from different saves"
        named_hidden += json.loads((work / "result.gltf").read_text())["buffers"][0]["uri"] != "result.bin"
    assert named_hidden > 0, "no kill landed while the .gltf named the hidden buffer"
    assert sorted(p.name for p in work.iterdir()) == ["result.bin", "result.gltf"]
    assert _state(work, list(new)) == new


def test_a_save_after_a_killed_one_cleans_up_and_gives_the_usual_files(big_inputs: Path, tmp_path: Path) -> None:
    """A .gltf left naming the hidden buffer (a kill between the two phases) is complete; the next save replaces
    it with the usual pair and removes the hidden buffer. A first save (no previous output) never makes one."""
    from kfusd.io.gltf import GltfDocument

    doc = GltfDocument.open(big_inputs / "big.gltf")
    dest = tmp_path / "result.gltf"
    hooked = []
    orig = os.replace

    def spy(src: object, dst: object) -> None:
        hooked.append(Path(os.fsdecode(dst)).name)
        orig(src, dst)

    try:
        os.replace = spy
        doc.save(doc.animations.clips, dest)
    finally:
        os.replace = orig
    assert hooked == ["result.bin", "result.gltf"]
    first = {p.name: p.read_bytes() for p in tmp_path.iterdir()}
    hidden = f".result.gltf.{hashlib.sha256(first['result.bin']).hexdigest()[:16]}.bin"
    (tmp_path / hidden).write_bytes(first["result.bin"])  # the state a kill between the phases leaves
    dest.write_text(first["result.gltf"].decode().replace('"result.bin"', json.dumps(hidden)))
    assert GltfDocument.open(dest).animations.clips[0].keys == doc.animations.clips[0].keys
    (tmp_path / f".result.gltf.{'0' * 16}.bin").write_bytes(b"left by an earlier kill")
    doc.save(doc.animations.clips, dest)
    assert {p.name: p.read_bytes() for p in tmp_path.iterdir()} == first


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
    """Two processes (different hash seeds: this one, which has saved other files before, and a fresh one), two
    folders with different absolute paths, the same thinned clips: identical bytes in every file written; the
    input folder unchanged."""
    outputs = []
    for run, save in (("first run", save_here), ("second/run", save_in_subprocess)):
        folder = tmp_path / run
        folder.mkdir(parents=True)
        for f in small_inputs.iterdir():
            shutil.copy2(f, folder / f.name)
        before = tree(folder)
        save(folder / name, folder / f"out{Path(name).suffix}", step=2)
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
    """Two processes (this one through kfusd_in_process, with its hash seed and its state, and a fresh one), two
    folders: the same output bytes; the inputs unchanged; no temporary left."""
    outputs = []
    for run, cli in (("a", kfusd_in_process), ("b b", kfusd)):
        folder = tmp_path / run
        _copy_inputs(small_inputs, folder)
        before = tree(folder)
        proc = cli("compress", name, *args, cwd=folder)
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
    proc = kfusd_in_process("compress", name, "--in-place", cwd=tmp_path)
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


@needs_reducer
@pytest.mark.parametrize(
    ("name", "max_error"),
    [
        ("walk.usda", "1mm"),
        ("walk.usda", "5mm"),
        ("wave.glb", "1mm"),
        ("wave.glb", "5mm"),
        ("clip.bvh", "5mm"),
    ],
    ids=["usda-1mm", "usda-5mm", "glb-1mm", "glb-5mm", "bvh-5mm"],
)
def test_compressing_an_output_again_stays_within_the_bound_of_the_original(
    small_inputs: Path, tmp_path: Path, name: str, max_error: str
) -> None:
    """original -> once -> twice -> thrice, each ``kfusd compress --max-error B``: kfusd.metric.measure(original,
    each) must stay within B (plus 1e-6 m of storage rounding), not grow towards 2B, 3B. Each USD and glTF output
    records what kfusd spent (Clip.prior, read back from the file), and that record is an honest upper bound of
    the measured error. (Before provenance, wave.glb at 5 mm measured 4.93, 6.06, 9.74 mm after three passes.)"""
    from kfusd.io import open_document
    from kfusd.metric import measure
    from kfusd.units import parse_length_m as parse_length

    _copy_inputs(small_inputs, tmp_path)
    src = tmp_path / name
    suffix = ".usda" if name.endswith(".bvh") else src.suffix
    passes = [tmp_path / f"{n}{suffix}" for n in ("once", "twice", "thrice")]
    for a, b in zip([src, *passes], passes, strict=False):
        proc = kfusd_in_process("compress", a.name, "-o", b.name, "--max-error", max_error, cwd=tmp_path)
        assert proc.returncode == 0, proc.stderr
    bound = parse_length(max_error)
    if name.endswith(".bvh"):  # compare in the output's model: the BVH converted once, unthinned
        src = _converted(src, tmp_path / f"full{suffix}")
    original = open_document(src).animations.clips
    errors = []
    for out in passes:
        reduced = open_document(out).animations.clips
        errors.append([measure(o, r).position_max_m for o, r in zip(original, reduced, strict=True)])
        if not name.endswith(".bvh"):  # the BVH conversion writers (kfusd.convert) record no provenance
            for r, e in zip(reduced, errors[-1], strict=True):
                assert r.prior is not None and r.prior["max_error_m"] == bound, (out.name, r.prior)
                assert e <= r.prior["error_m"] + 1e-6, (out.name, e, r.prior)
    assert all(e <= bound + 1e-6 for row in errors for e in row), (bound, errors)


def _chain_clip(frames: int, rate: float, cubic: bool = False, prior: dict | None = None) -> Clip:
    """Three 30 cm bones swinging about x, one rotation track each at ``rate`` Hz; CUBICSPLINE with random
    tangents (wiggles between the keys that the keys alone do not show) when ``cubic``."""
    rng = np.random.default_rng(1)
    t = np.arange(frames) / rate
    joints = [Joint("root", -1), Joint("a", 0, np.array([0, 0.3, 0])), Joint("b", 1, np.array([0, 0.3, 0]))]
    tracks = []
    for j in range(3):
        angle = 0.3 * np.sin(2 * np.pi * 0.5 * t + j)
        q = np.stack([np.sin(angle / 2), 0 * angle, 0 * angle, np.cos(angle / 2)], axis=1)
        tangents = rng.normal(0, 3.0, (frames, 4)) * np.array([1, 0, 0, 0]) if cubic else None
        interpolation = Interpolation.CUBICSPLINE if cubic else Interpolation.LINEAR
        tracks.append(Track(f"r{j}", j, Kind.ROTATION, t, q, interpolation, "", tangents, tangents))
    return Clip("swing", Skeleton(joints), tracks, prior=prior)


def _prior(error_m: float, rate: float | None = None, max_error_m: float = 0.005) -> dict:
    return {"version": 1, "max_error_m": max_error_m, "error_m": error_m, "weights_error": 0.0, "sample_rate_hz": rate}


@needs_reducer
def test_a_first_compression_records_what_it_spent() -> None:
    from kfusd.compress import CompressOptions, reduce_clip

    clip = _chain_clip(121, 60.0)
    res = reduce_clip(clip, CompressOptions(max_error_m=0.005))
    assert res.reduced.keys < clip.keys and res.notes == []
    assert res.reduced.prior == {
        "version": 1,
        "max_error_m": 0.005,
        "error_m": res.error.position_max_m,
        "weights_error": 0.0,
        "sample_rate_hz": 60.0,
    }
    budget = reduce_clip(clip, CompressOptions(max_error_m=0.005, keep=0.2))  # no bound: none recorded
    assert budget.reduced.prior["max_error_m"] is None and budget.reduced.prior["error_m"] > 0


@needs_reducer
def test_a_re_compression_spends_only_what_is_left_of_the_bound() -> None:
    """An input kfusd thinned to 4 mm, compressed again at 5 mm: this pass may add at most 1 mm (the report's
    error, against its input, says so), the record says 4 mm + what it added, the note the total."""
    from kfusd.compress import CompressOptions, reduce_clip

    dense = reduce_clip(_chain_clip(121, 60.0), CompressOptions(max_error_m=0.0005)).reduced
    options = CompressOptions(max_error_m=0.005)
    fresh = reduce_clip(dataclasses.replace(dense, prior=None), options)
    again = reduce_clip(dataclasses.replace(dense, prior=_prior(0.004, 60.0)), options)
    assert again.error.position_max_m <= 0.001 < fresh.error.position_max_m
    assert fresh.reduced.keys < again.reduced.keys <= dense.keys
    spent = again.reduced.prior["error_m"]
    assert 0.004 + again.error.position_max_m <= spent <= 0.005
    (note,) = again.notes
    assert note.startswith("swing: already thinned by kfusd to 4 mm; ") and "1 mm left under 5 mm" in note, note


@needs_reducer
@pytest.mark.parametrize("method", ["bounded", "paper"])
def test_a_re_compression_with_no_budget_left_keeps_the_clip_and_says_so(method: str) -> None:
    from kfusd.compress import CompressOptions, reduce_clip

    clip = _chain_clip(121, 60.0, prior=_prior(0.00497, 60.0))
    res = reduce_clip(clip, CompressOptions(max_error_m=0.005, method=method))
    if method == "paper":  # no bound to keep: it reduces, and the note tells the total against the original
        assert res.reduced.keys < clip.keys
        assert res.reduced.prior["max_error_m"] is None
        assert res.reduced.prior["error_m"] == pytest.approx(0.00497 + res.error.position_max_m)
        assert "now at most" in res.notes[0]
        return
    assert res.reduced is clip and res.error.position_max_m < 1e-6  # float32 storage rounding of the test clip
    assert res.notes == ["swing: already thinned by kfusd to 4.97 mm; no error budget left under 5 mm; kept as it is"]


@needs_reducer
def test_a_re_compression_keeps_the_budget_between_the_inputs_keys() -> None:
    """The reducer verifies at its input's own keys. A CUBICSPLINE input whose curves wiggle between its keys,
    reduced at 5 mm, is 5 mm off at those keys but more between them (the control: ~70 mm before CUBICSPLINE
    reductions were verified at the midpoints of their samples too, 6.5 mm since). With the original's sample
    rate on record (100 Hz), the re-compression is held to the bound at every original sample time."""
    from kfusd.compress import CompressOptions, reduce_clip
    from kfusd.metric import measure

    options = CompressOptions(max_error_m=0.005)
    grid = np.arange(401) / 100.0
    clip = _chain_clip(41, 10.0, cubic=True)
    control = reduce_clip(clip, options)
    assert control.error.position_max_m <= 0.005 < measure(clip, control.reduced, times=grid).position_max_m
    again = reduce_clip(dataclasses.replace(clip, prior=_prior(0.0, 100.0)), options)
    between = measure(clip, again.reduced, times=grid).position_max_m
    assert between <= 0.005 and again.reduced.keys < clip.keys
    assert again.reduced.prior["error_m"] == pytest.approx(max(between, again.error.position_max_m))


@needs_reducer
def test_a_re_compression_that_cannot_keep_the_budget_between_keys_keeps_the_clip(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """With a single attempt (the first, at the whole budget, breaks it between the keys) the clip stays as read."""
    import kfusd.reduce.clip
    from kfusd.options import CompressOptions
    from kfusd.reduce.clip import reduce_clip

    monkeypatch.setattr(kfusd.reduce.clip, "PRIOR_ATTEMPTS", 1)
    clip = _chain_clip(41, 10.0, cubic=True, prior=_prior(0.0, 100.0))
    res = reduce_clip(clip, CompressOptions(max_error_m=0.005))
    assert res.reduced is clip
    assert res.notes[0].endswith("at its own keys broke it between them; kept as it is"), res.notes


@needs_reducer
def test_a_recorded_sample_rate_asking_for_too_many_samples_is_not_used() -> None:
    from kfusd.compress import CompressOptions, reduce_clip

    res = reduce_clip(_chain_clip(61, 60.0, prior=_prior(0.001, 1e308)), CompressOptions(max_error_m=0.005))
    assert res.notes[0] == "swing: recorded sample rate 1e+308 Hz asks for too many samples; not used"
    assert res.reduced.keys < 61 and res.error.position_max_m <= 0.004


def test_uniform_sample_rates_are_recognised() -> None:
    from kfusd.compress import prior_times, uniform_rate

    frames = np.arange(20000)
    assert uniform_rate((frames / 30.0).astype(np.float32)) == 30.0  # float32 seconds, 11 minutes
    assert uniform_rate(frames / 29.97) == pytest.approx(29.97)
    assert uniform_rate(10.0 + frames[:100] / 120.0) == 120.0
    jitter = frames[:100] / 30.0 + np.random.default_rng(0).uniform(-0.002, 0.002, 100)
    assert uniform_rate(jitter) is None and uniform_rate(np.array([0.0, 1.0])) is None
    clip = _chain_clip(11, 10.0)
    times = prior_times(clip, 100.0)
    assert len(times) == 101 and times[0] == 0.0 and times[-1] == pytest.approx(1.0)
    assert prior_times(clip, 1e9) is None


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
