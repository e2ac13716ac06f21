"""The report's input gzip size measured on a thread from the start of a run (:class:`kfusd.report.InputGzip`):
the same figure :func:`kfusd.report.gzip_bytes` gives, from the files as they were when the run started; and
``short_name`` defined once, in :mod:`kfusd.errors`."""

from __future__ import annotations

import gzip
import json
import os
import sys
from pathlib import Path

import numpy as np
import pytest

from kfusd.convert import write_gltf
from kfusd.model import Clip, Joint, Kind, Skeleton, Track
from kfusd.report import InputGzip, _input_files, build_report, dumps, gzip_bytes


def _clip(frames: int = 90) -> Clip:
    """A 3-joint chain, rotations and a root translation keyed at every frame (30 fps), some noise."""
    rng = np.random.default_rng(3)
    skeleton = Skeleton([Joint(f"j{i}", i - 1, translation=np.array([0.0, 0.2, 0.0])) for i in range(3)])
    t = np.arange(frames) / 30.0
    tracks = []
    for i in range(3):
        angle = 0.5 * np.sin(2.0 * t + i) + rng.normal(scale=0.002, size=frames)
        q = np.stack([np.sin(angle / 2), np.zeros(frames), np.zeros(frames), np.cos(angle / 2)], axis=1)
        tracks.append(Track(f"j{i}.rotation", i, Kind.ROTATION, t, q))
    root = np.stack([np.sin(t), np.zeros(frames), 0.3 * t], axis=1)
    tracks.append(Track("j0.translation", 0, Kind.TRANSLATION, t, root))
    return Clip("walk", skeleton, tracks, frame_rate=30.0)


@pytest.fixture(scope="module")
def inputs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    folder = tmp_path_factory.mktemp("gzip")
    out = {}
    for name in ("rig.glb", "rig.gltf"):
        write_gltf(_clip(), folder / name, with_mesh=False)
        out[name] = folder / name
    return out


def _gzip_size(paths: list[Path]) -> int:
    """The reference: Python's gzip module at level 9, file by file."""
    return sum(len(gzip.compress(p.read_bytes(), compresslevel=9, mtime=0)) for p in paths)


@pytest.mark.parametrize("name", ["rig.glb", "rig.gltf"])
@pytest.mark.parametrize("threads", ["2", "1"])
def test_input_gzip_gives_the_gzip_size_of_the_file_and_its_buffers(
    inputs: dict[str, Path], name: str, threads: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("KFUSD_THREADS", threads)  # 1: no thread, computed when asked
    path = inputs[name]
    files = _input_files(path)
    assert len(files) == (2 if name.endswith(".gltf") else 1)
    with InputGzip(path) as measured:
        assert measured.files == files
        assert measured.result() == gzip_bytes(files) == _gzip_size(files)


def test_input_gzip_measures_the_files_as_they_were_when_it_started(
    inputs: dict[str, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """An in-place run replaces the input after the reduction: the figure stays the original's (the files are
    opened at the start; with one thread they are read only when the figure is asked for, after the replace)."""
    monkeypatch.setenv("KFUSD_THREADS", "1")
    path = tmp_path / "rig.glb"
    path.write_bytes(inputs["rig.glb"].read_bytes())
    before = _gzip_size([path])
    with InputGzip(path) as measured:
        other = tmp_path / "other.glb"
        other.write_bytes(os.urandom(50_000))
        os.replace(other, path)  # as an atomic write does
        assert measured.result() == before != _gzip_size([path])


def test_input_gzip_reads_nothing_of_other_formats_nor_of_a_fifo(tmp_path: Path) -> None:
    bvh = tmp_path / "a.bvh"
    bvh.write_text("HIERARCHY\n")
    with InputGzip(bvh) as measured:
        assert measured.files == [] and measured.result() is None
    if sys.platform != "win32":
        fifo = tmp_path / "pipe.glb"
        os.mkfifo(fifo)
        with InputGzip(fifo) as measured:  # would block on open or read if it were opened as a file
            assert measured.result() is None


def test_closed_early_stops_without_a_figure(inputs: dict[str, Path], monkeypatch: pytest.MonkeyPatch) -> None:
    """A run that fails closes it (the ``with``): the thread ends, no file stays open; no figure is made up."""
    monkeypatch.setenv("KFUSD_THREADS", "1")
    measured = InputGzip(inputs["rig.glb"])
    measured.close()
    assert measured.result() is None


def _without_times(value: object) -> object:
    if isinstance(value, dict):
        return {k: _without_times(v) for k, v in value.items() if k not in ("wall_seconds", "seconds")}
    if isinstance(value, list):
        return [_without_times(v) for v in value]
    return value


def test_api_report_is_the_report_built_without_the_thread(inputs: dict[str, Path], tmp_path: Path) -> None:
    """``kfusd.api.compress`` starts the input's gzip with the run: its report, time fields aside, is the one
    :func:`build_report` gives computing the figure itself; a measurement of another file is not used."""
    from kfusd.api import compress

    src = inputs["rig.glb"]
    report = compress(src, tmp_path / "rig.kf.glb", report=False, max_error="1mm")
    assert report.data["input"]["gzip_bytes"] == _gzip_size([src])
    rebuilt = build_report(report.result)
    assert _without_times(json.loads(dumps(rebuilt))) == _without_times(json.loads(report.to_json()))
    with InputGzip(inputs["rig.gltf"]) as elsewhere:
        other = build_report(report.result, input_gzip=elsewhere)
    assert other["input"]["gzip_bytes"] == _gzip_size([src])


def test_short_name_is_defined_once_in_errors() -> None:
    """One-line messages built below the report (a reader's, a check's) shorten names with kfusd.errors'."""
    import kfusd.errors
    import kfusd.inspect
    import kfusd.report

    assert kfusd.report.short_name is kfusd.errors.short_name is kfusd.inspect.short_name
    assert kfusd.errors.short_name.__module__ == "kfusd.errors"
    long = "Armature|" + "x" * 100 + "_L"
    cut = kfusd.errors.short_name(long)
    assert len(cut) == kfusd.errors.NAME_CHARS and cut.endswith("_L") and "…" in cut
