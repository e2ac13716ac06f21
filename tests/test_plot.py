"""Pictures of a compress run: which files, their names, that they are real non-blank PNGs of the expected size,
deterministic; named joints; weights; a clear error without matplotlib."""

from __future__ import annotations

import hashlib
import sys
from pathlib import Path

import numpy as np
import pytest
from builders.report import short_bvh, write_bvh

from kfusd.compress import CompressOptions, compress_file
from kfusd.errors import UsageError

pytest.importorskip("matplotlib", reason="plots need the optional extra kfusd[plot]")

from matplotlib.image import imread  # noqa: E402

from kfusd.plot import choose_joints, plot_result, point_errors_mm  # noqa: E402

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def assert_real_png(path: Path, min_size: tuple[int, int] = (800, 300)) -> np.ndarray:
    assert path.read_bytes()[:8] == PNG_MAGIC
    img = imread(path)
    h, w = img.shape[:2]
    assert w >= min_size[0] and h >= min_size[1]
    assert float(img[..., :3].std()) > 0.05  # drawn, not blank
    return img


def test_default_plots_are_the_worst_joints_with_deterministic_names(tmp_path: Path) -> None:
    src = write_bvh(tmp_path / "walk.bvh", frames=90)
    result = compress_file(src, None, CompressOptions(method="paper"), dry_run=True)
    files = plot_result(result, tmp_path / "plots")
    times, errors = point_errors_mm(result.clips[0], result.options.virtual_distance_m)
    chosen = choose_joints(result.clips[0], errors)
    names = result.clips[0].original.skeleton.names
    assert len(chosen) == 3 and set(chosen) <= {0, 1, 2}  # joints with channels (not the end site)
    peaks = errors.max(axis=0)
    assert list(peaks[chosen]) == sorted(peaks[chosen], reverse=True)
    expected = ["walk.a00.error.png"] + [f"walk.a00.j{j:03d}.{names[j]}.png" for j in chosen]
    assert [f.name for f in files] == expected
    assert sorted(p.name for p in (tmp_path / "plots").iterdir()) == sorted(expected)
    for f in files:
        assert_real_png(f)
    # same inputs, same pixels (and bytes)
    again = plot_result(result, tmp_path / "again")
    for a, b in zip(files, again, strict=True):
        assert hashlib.sha256(a.read_bytes()).digest() == hashlib.sha256(b.read_bytes()).digest()


def test_named_joints_and_unknown_joint(tmp_path: Path) -> None:
    src = write_bvh(tmp_path / "walk.bvh", frames=60)
    result = compress_file(src, None, CompressOptions(method="paper"), dry_run=True)
    files = plot_result(result, tmp_path / "plots", joints=["Hips"])
    assert [f.name for f in files] == ["walk.a00.error.png", "walk.a00.j000.Hips.png"]
    hips = assert_real_png(files[1], (800, 900))  # 3 rotation + 3 translation panels + the error panel
    spine = assert_real_png(plot_result(result, tmp_path / "spine", joints=["Spine"])[1])
    assert hips.shape[0] > spine.shape[0]  # the root also shows its translation
    with pytest.raises(UsageError, match="no joint named 'Tail'"):
        plot_result(result, tmp_path / "none", joints=["Hips", "Tail"])
    assert not (tmp_path / "none").exists()  # refused before drawing


@pytest.mark.corpus
def test_cmu_clip_plots(corpus: Path, tmp_path: Path) -> None:
    src = short_bvh(corpus / "bvh" / "cmu_131_01.bvh", tmp_path / "cmu.bvh", frames=240)
    result = compress_file(src, None, CompressOptions(), dry_run=True)
    files = plot_result(result, tmp_path)
    assert len(files) == 4 and files[0].name == "cmu.a00.error.png"
    for f in files:
        assert_real_png(f)


@pytest.mark.corpus
def test_morph_weights_plot(corpus: Path, tmp_path: Path) -> None:
    result = compress_file(corpus / "gltf" / "AnimatedMorphCube.glb", None, CompressOptions(), dry_run=True)
    files = plot_result(result, tmp_path)
    assert [f.name for f in files] == ["AnimatedMorphCube.a00.weights.png"]
    assert_real_png(files[0])


def test_missing_matplotlib_is_a_usage_error(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    src = write_bvh(tmp_path / "walk.bvh", frames=30)
    result = compress_file(src, None, CompressOptions(method="paper"), dry_run=True)
    for name in [m for m in sys.modules if m == "matplotlib" or m.startswith("matplotlib.")]:
        monkeypatch.setitem(sys.modules, name, None)  # what an environment without the extra looks like to import
    monkeypatch.setitem(sys.modules, "matplotlib", None)
    with pytest.raises(UsageError, match=r"pip install 'kfusd\[plot\]'"):
        plot_result(result, tmp_path / "plots")
    assert not (tmp_path / "plots").exists()


def test_translation_axes_have_no_offset_text_and_no_label_is_clipped(
    corpus: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """CesiumMan's neck translation is nearly constant (-52.0398 mm +- 1e-4): its ticks read as plain values, not
    ``1e-5-52.04`` offset text, and every y label and tick label lies inside the figure (issue 14.13)."""
    import kfusd.plot as plot

    figures = []
    real_save = plot._save

    def keep(fig, canvas_cls, path):
        out = real_save(fig, canvas_cls, path)
        figures.append(fig)
        return out

    monkeypatch.setattr(plot, "_save", keep)
    result = compress_file(corpus / "gltf" / "CesiumMan.glb", None, CompressOptions(), dry_run=True)
    plot.plot_result(result, tmp_path, ["Skeleton_neck_joint_2"])
    fig = next(f for f in figures if any("translation" in ax.get_ylabel() for ax in f.axes))
    renderer = fig.canvas.get_renderer()
    for ax in fig.axes:
        assert ax.yaxis.get_offset_text().get_text() == "", ax.get_ylabel()
        assert ax.get_tightbbox(renderer).x0 >= 0, ax.get_ylabel()
