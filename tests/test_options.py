"""The option schema (kfusd/options.py) and what users meet through it, run as users run kfusd on real files: the
command line's ``main`` in-process (``run``), a ``python -m kfusd`` subprocess where a hang must be stopped. Each
case here failed (wrong exit code, a usage block, a traceback, or a silently wrong result with exit 0) before the
schema (issue 14 items 1, 5, 9; issue 16 item 7; issue 19 class 5)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from builders.cli import kfusd_in_process, kfusd_process
from builders.pipeline import dense_gltf, dense_usd

import kfusd
import kfusd.config

ROOT = Path(__file__).resolve().parents[1]
SAMPLES = ROOT / "samples"


def run(*args: str | Path, cwd: Path, timeout: float | None = None) -> subprocess.CompletedProcess[str]:
    """``kfusd ARGS`` in ``cwd``: in this process (:func:`builders.cli.kfusd_in_process`, the same code from
    argument parsing to exit code, stdout/stderr captured at the file-descriptor level); with a ``timeout`` (the
    must-not-block cases: a FIFO, /dev/zero) a real ``python -m kfusd`` process (:func:`builders.cli.kfusd_process`)
    that the timeout can stop, so a regression fails the test instead of hanging the suite."""
    if timeout is None:
        return kfusd_in_process(*args, cwd=cwd)
    return kfusd_process(*args, cwd=cwd, timeout=timeout)


def one_line_error(proc: subprocess.CompletedProcess[str], *needles: str) -> str:
    """Assert exit 2 with exactly one ``kfusd: error:`` line on stderr (no usage block, no traceback)."""
    assert proc.returncode == 2, (proc.returncode, proc.stderr)
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith("kfusd: error: "), lines[0]
    assert "Traceback" not in proc.stderr and "usage:" not in proc.stderr
    for needle in needles:
        assert needle in lines[0], lines[0]
    return lines[0]


def files(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.fixture
def walk(tmp_path: Path) -> Path:
    """A dense USD character in tmp_path (with a kfusd.toml-free folder: --no-config is not needed)."""
    return dense_usd(tmp_path / "walk.usda")


@pytest.fixture
def wave(tmp_path: Path) -> Path:
    return dense_gltf(tmp_path / "wave.glb")


# ------------------------------------------------------------------------------------------------ schema


def test_readme_options_table_is_the_schema() -> None:
    from kfusd.options import markdown_table

    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    start = readme.index("<!-- options table: generated")
    start = readme.index("\n", start) + 1
    end = readme.index("<!-- end of options table -->")
    assert readme[start:end] == markdown_table("compress")


def test_every_option_is_on_the_command_line_in_config_files_and_in_make_options(tmp_path: Path) -> None:
    from kfusd.options import OPTIONS

    helps = {cmd: run(cmd, "--help", cwd=tmp_path).stdout for cmd in ("compress", "check", "convert")}
    for o in OPTIONS:
        for cmd in o.commands:
            assert o.flag in helps[cmd], (cmd, o.flag)
    config_doc = kfusd.config.__doc__ or ""
    for o in OPTIONS:
        assert o.key in config_doc, o.key
    for o in OPTIONS:
        if "compress" in o.commands and o.default is not None:
            method = {} if o.key == "method" else {"method": o.methods[0]}
            kfusd.make_options(**{o.key: o.default}, **method)


def test_make_options_refit_works_and_reaches_the_report(walk: Path, tmp_path: Path) -> None:
    options = kfusd.make_options(refit=True)
    assert options.refit is True
    report = kfusd.compress_asset(walk, tmp_path / "out.usda", refit=True, report=False)
    assert report.data["options"]["refit"] is True


def test_make_options_refuses_what_the_cli_refuses() -> None:
    from kfusd.compress import CompressOptions

    with pytest.raises(kfusd.errors.UsageError, match="finite"):
        kfusd.make_options(max_rotation=float("inf"))
    with pytest.raises(kfusd.errors.UsageError, match="has no unit"):
        kfusd.make_options(max_error="1")
    with pytest.raises(kfusd.errors.UsageError, match="applies only to --method bounded"):
        kfusd.make_options(method="paper", max_error="1mm")
    with pytest.raises(kfusd.errors.UsageError, match="unknown option"):
        kfusd.make_options(max_eror="1mm")
    assert kfusd.make_options(max_error=0.002).max_error_m == pytest.approx(0.002)  # Python numbers are metres
    with pytest.raises(kfusd.errors.UsageError):
        CompressOptions(max_weight_error=float("nan"))


# ------------------------------------------------------------------------------------------------ non-finite


@pytest.mark.parametrize(
    "args, needle",
    [
        (["--max-rotation", "inf"], "--max-rotation: must be a finite number"),
        (["--max-rotation", "nan"], "--max-rotation: must be a finite number"),
        (["--max-weight-error", "1e400"], "--max-weight-error: must be a finite number"),
        (["--max-error", "infmm"], "--max-error"),
        (["--threshold", "-inf", "--method", "paper"], "--threshold"),
    ],
)
def test_non_finite_options_are_refused_before_anything_is_written(
    walk: Path, tmp_path: Path, args: list[str], needle: str
) -> None:
    before = files(tmp_path)
    one_line_error(run("compress", walk.name, *args, cwd=tmp_path), needle, "see kfusd compress --help")
    assert files(tmp_path) == before


@pytest.mark.parametrize(
    "line, needle",
    [
        ("max_weight_error = inf", "config key 'max_weight_error': must be a finite number"),
        ("max_rotation = nan", "config key 'max_rotation': must be a finite number"),
        ("keep = 1.5", "config key 'keep'"),
        ('max_error = "-2mm"', "config key 'max_error'"),
    ],
)
def test_non_finite_config_values_are_refused_naming_the_file(
    walk: Path, tmp_path: Path, line: str, needle: str
) -> None:
    (tmp_path / "kfusd.toml").write_text(line + "\n", encoding="utf-8")
    before = files(tmp_path)
    text = one_line_error(run("compress", walk.name, cwd=tmp_path), needle)
    assert "kfusd.toml" in text
    assert files(tmp_path) == before


# ------------------------------------------------------------------------------------------------ 14.1 units


@pytest.mark.parametrize("value", ["1", "0.5", "2e-3"])
def test_a_length_without_a_unit_is_refused_on_the_command_line(walk: Path, tmp_path: Path, value: str) -> None:
    before = files(tmp_path)
    one_line_error(
        run("compress", walk.name, "--max-error", value, cwd=tmp_path), "has no unit", f"{value}mm", "--help"
    )
    one_line_error(run("compress", walk.name, "--virtual-distance", value, cwd=tmp_path), "has no unit")
    assert files(tmp_path) == before


@pytest.mark.parametrize("line", ["max_error = 5", 'max_error = "5"', "virtual_distance = 0.1"])
def test_a_length_without_a_unit_is_refused_in_a_config_file(walk: Path, tmp_path: Path, line: str) -> None:
    (tmp_path / "pyproject.toml").write_text(f"[tool.kfusd]\n{line}\n", encoding="utf-8")
    before = files(tmp_path)
    one_line_error(run("compress", walk.name, cwd=tmp_path), "pyproject.toml", "has no unit", "mm")
    assert files(tmp_path) == before


def test_lengths_with_units_still_work(walk: Path, tmp_path: Path) -> None:
    proc = run("compress", walk.name, "--max-error", "0.5mm", "--virtual-distance", "5cm", "--json", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    report = json.loads((tmp_path / "walk.kf.report.json").read_text())
    assert report["options"]["max_error_m"] == pytest.approx(0.0005)
    assert report["options"]["virtual_distance_m"] == pytest.approx(0.05)
    assert report["options"]["max_error_source"] == "option"


def test_units_take_lengths_with_units(tmp_path: Path) -> None:
    src = tmp_path / "clip.bvh"
    src.write_bytes((SAMPLES / "cmu_131_01_short.bvh").read_bytes())
    keys = {}
    for units in ("cm", "0.01m", "10mm"):
        proc = run("compress", src.name, "--units", units, "--report", "-", cwd=tmp_path)
        assert proc.returncode == 0, proc.stderr
        report = json.loads(proc.stdout)
        assert report["options"]["bvh_units"] == pytest.approx(0.01)
        keys[units] = report["keys_after"]
    assert len(set(keys.values())) == 1, keys
    one_line_error(run("compress", src.name, "--units", "0.01", cwd=tmp_path), "--units", "cm")
    one_line_error(run("compress", src.name, "--units", "furlong", cwd=tmp_path), "--units")


# ------------------------------------------------------------------------------------------------ 14.5 conflicts


@pytest.mark.parametrize(
    "args, needle",
    [
        (["--method", "paper", "--max-error", "1mm"], "--max-error applies only to --method bounded"),
        (["--method", "paper", "--refit"], "--refit applies only to --method bounded"),
        (["--method", "paper", "--max-rotation", "2"], "--max-rotation applies only"),
        (["--threshold", "0.2"], "--threshold applies only to --method paper"),
        (["--keep", "0.3", "--max-error", "1mm"], "--keep and --max-error exclude each other"),
        (["--keep", "0.3", "--max-weight-error", "0.01"], "--keep and --max-weight-error exclude each other"),
    ],
)
def test_contradictory_options_are_refused_in_one_line(
    walk: Path, tmp_path: Path, args: list[str], needle: str
) -> None:
    before = files(tmp_path)
    one_line_error(run("compress", walk.name, *args, cwd=tmp_path), needle, "see kfusd compress --help")
    assert files(tmp_path) == before


def test_a_command_line_bound_against_a_config_method_is_refused_naming_the_file(walk: Path, tmp_path: Path) -> None:
    (tmp_path / "kfusd.toml").write_text('method = "paper"\n', encoding="utf-8")
    one_line_error(run("compress", walk.name, "--max-error", "1mm", cwd=tmp_path), "method in", "kfusd.toml")


def test_config_keys_of_the_other_method_are_ignored(walk: Path, tmp_path: Path) -> None:
    """A studio file may hold defaults for both methods: the ones for the method not in use do not apply."""
    (tmp_path / "kfusd.toml").write_text('max_error = "2mm"\nthreshold = 0.2\n', encoding="utf-8")
    proc = run("compress", walk.name, "--report", "-", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["options"]["max_error_m"] == pytest.approx(0.002)
    proc = run("compress", walk.name, "--method", "paper", "--report", "-", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["options"]["threshold"] == pytest.approx(0.2)


def test_help_says_which_options_apply_to_which_method(tmp_path: Path) -> None:
    text = " ".join(run("compress", "--help", cwd=tmp_path).stdout.split())
    assert "[--method paper] paper method: the ISD refinement threshold" in text
    assert "ignores every bound" in text
    assert "excludes --max-error" in text


# ------------------------------------------------------------------------------------------------ 14.9 one line


@pytest.mark.parametrize(
    "args, needle",
    [
        (["compress", "walk.usda", "--max-error", "-1mm"], "--max-error"),
        (["compress", "walk.usda", "--max-error=-1mm"], "must be a positive"),
        (["compress", "walk.usda", "--keep", "30%"], "--keep"),
        (["compress", "walk.usda", "--method", "fast"], "invalid choice"),
        (["compress", "walk.usda", "--jobs", "two"], "--jobs"),
        (["compress"], "required"),
        (["compress", "walk.usda", "--frobnicate"], "unrecognized arguments"),
        (["check", "walk.usda", "--max-savings", "2"], "--max-savings"),
        (["frobnicate"], "invalid choice"),
    ],
)
def test_argparse_errors_are_one_line_with_a_pointer_to_help(
    walk: Path, tmp_path: Path, args: list[str], needle: str
) -> None:
    text = one_line_error(run(*args, cwd=tmp_path), needle)
    assert text.endswith("--help)"), text


# ------------------------------------------------------------------------------------------------ 19.5 hostile


@pytest.mark.parametrize(
    "text, needle",
    [
        ("tool = 5\n", "[tool] must be a table"),
        ("tool = [1, 2]\n", "[tool] must be a table"),
        ("[tool]\nkfusd = 3\n", "the kfusd config must be a table"),
        ("[tool.kfusd]\nmax_error = [1]\n", "config key 'max_error'"),
        ("[tool.kfusd]\nx = " + "[" * 5000 + "]" * 5000 + "\n", "pyproject.toml"),
    ],
)
def test_a_hostile_pyproject_above_the_input_is_one_line_exit_2(
    wave: Path, tmp_path: Path, text: str, needle: str
) -> None:
    (tmp_path / "pyproject.toml").write_text(text, encoding="utf-8")
    (tmp_path / "shots").mkdir()
    src = wave.rename(tmp_path / "shots" / wave.name)
    before = files(tmp_path)
    one_line_error(run("compress", src, cwd=tmp_path), needle, "pyproject.toml")
    assert files(tmp_path) == before


def test_a_fifo_as_config_is_refused_without_blocking(wave: Path, tmp_path: Path) -> None:
    fifo = tmp_path / "studio.toml"
    os.mkfifo(fifo)
    one_line_error(run("compress", wave.name, "--config", fifo.name, cwd=tmp_path, timeout=30), "not a regular file")
    one_line_error(run("compress", wave.name, "--config", "/dev/zero", cwd=tmp_path, timeout=30), "not a regular file")
    assert not (tmp_path / "wave.kf.glb").exists()


def test_report_refuses_fifo_device_deep_json_and_folders_in_one_line(tmp_path: Path) -> None:
    fifo = tmp_path / "r.json"
    os.mkfifo(fifo)
    one_line_error(run("report", fifo.name, cwd=tmp_path, timeout=30), "not a regular file")
    one_line_error(run("report", "/dev/zero", cwd=tmp_path, timeout=30), "not a regular file")
    (tmp_path / "zero.json").symlink_to("/dev/zero")
    one_line_error(run("report", "zero.json", cwd=tmp_path, timeout=30), "not a regular file")
    (tmp_path / "deep.json").write_text("[" * 100_000 + "]" * 100_000, encoding="utf-8")
    one_line_error(run("report", "deep.json", cwd=tmp_path, timeout=30), "nested too deeply")
    deep_inside = '{"report_version": 2, "input": ' + "[" * 100_000 + "]" * 100_000 + "}"
    (tmp_path / "inside.json").write_text(deep_inside, encoding="utf-8")
    one_line_error(run("report", "inside.json", cwd=tmp_path, timeout=30), "inside.json")
    (tmp_path / "folder.json").mkdir()
    one_line_error(run("report", "folder.json", cwd=tmp_path, timeout=30), "a folder")


# ------------------------------------------------------------------------------------------------ 14.11 sizes


def scaled_usd(path: Path, meters_per_unit: float) -> Path:
    """The dense USD character (0.9 m across in centimetres) with its stage's metersPerUnit rewritten, so the same
    motion is 0.9 m * meters_per_unit / 0.01 across in the world."""
    dense_usd(path, meters_per_unit=0.01)
    text = path.read_text(encoding="utf-8")
    assert "metersPerUnit = 0.01" in text
    path.write_text(text.replace("metersPerUnit = 0.01", f"metersPerUnit = {meters_per_unit!r}"), encoding="utf-8")
    return path


def _bounds(report: dict) -> dict:
    (entry,) = report["options"]["bounds"]
    return entry


def test_the_default_bound_fits_a_tiny_skeleton(tmp_path: Path) -> None:
    """A skeleton 0.9 mm across (like a USD test asset): 1 mm would be more than its size; the default is 1/2000
    of its size, and the verified error stays within it."""
    src = scaled_usd(tmp_path / "tiny.usda", 1e-5)
    proc = run("compress", src.name, "--report", "-", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    report = json.loads(proc.stdout)
    bounds = _bounds(report)
    assert 1e-4 < bounds["size_m"] < 1e-2
    assert bounds["max_error_m"] == pytest.approx(bounds["size_m"] / 2000)
    assert report["summary"]["max_position_error_mm"] / 1e3 <= bounds["max_error_m"] * (1 + 1e-9)
    assert report["options"]["max_error_source"] == "default"
    assert "bound " in proc.stderr and "skeleton" in proc.stderr and "(default" in proc.stderr


def test_the_default_bound_is_1mm_on_a_large_skeleton(tmp_path: Path) -> None:
    src = scaled_usd(tmp_path / "big.usda", 1.0)  # 90 m across
    report = json.loads(run("compress", src.name, "--report", "-", "-q", cwd=tmp_path).stdout)
    bounds = _bounds(report)
    assert bounds["size_m"] > 10
    assert bounds["max_error_m"] == pytest.approx(0.001)


def test_relative_lengths_are_taken_of_the_skeleton_size(tmp_path: Path) -> None:
    src = scaled_usd(tmp_path / "big.usda", 1.0)
    proc = run("compress", src.name, "--max-error", "0.05%", "--virtual-distance", "5%", "--report", "-", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    report = json.loads(proc.stdout)
    bounds = _bounds(report)
    assert bounds["max_error_m"] == pytest.approx(bounds["size_m"] * 0.0005)  # no 1 mm cap when given relative
    assert bounds["max_error_m"] > 0.001
    assert bounds["virtual_distance_m"] == pytest.approx(bounds["size_m"] * 0.05)
    assert report["options"]["max_error_source"] == "option"
    assert report["summary"]["max_position_error_mm"] / 1e3 <= bounds["max_error_m"] * (1 + 1e-9)
    assert "0.05% of the skeleton's size" in proc.stderr


def test_the_bound_source_names_the_config_file(walk: Path, tmp_path: Path) -> None:
    (tmp_path / "kfusd.toml").write_text('max_error = "3mm"\n', encoding="utf-8")
    proc = run("compress", walk.name, "--report", "-", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    report = json.loads(proc.stdout)
    assert report["options"]["max_error_source"].endswith("kfusd.toml")
    assert _bounds(report)["max_error_m"] == pytest.approx(0.003)
    assert "kfusd.toml" in proc.stderr.splitlines()[1] and "bound 3 mm" in proc.stderr


# ------------------------------------------------------------------------------------------------ 14.10, 14.12


def test_morph_animation_summary_shows_the_weight_error(tmp_path: Path, corpus: Path) -> None:
    src = tmp_path / "cube.glb"
    src.write_bytes((corpus / "gltf" / "AnimatedMorphCube.glb").read_bytes())
    proc = run("compress", src.name, "--dry-run", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    animation = next(ln for ln in proc.stderr.splitlines() if ln.startswith("  Square:"))
    assert "max weight error" in animation and "position error" not in animation, animation
    assert "weights within 0.001" in proc.stderr


def test_a_glb_without_animation_says_nothing_to_reduce(tmp_path: Path) -> None:
    import struct

    text = json.dumps({"asset": {"version": "2.0"}, "scenes": [{"nodes": [0]}], "scene": 0, "nodes": [{}]})
    body = text.encode() + b" " * (-len(text) % 4)
    (tmp_path / "still.glb").write_bytes(
        struct.pack("<III", 0x46546C67, 2, 20 + len(body)) + struct.pack("<II", len(body), 0x4E4F534A) + body
    )
    proc = run("compress", "still.glb", "--dry-run", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert "warning: no animation in the file: nothing to reduce" in proc.stderr


def test_paper_table_has_a_legend_and_averages_moving_joints(tmp_path: Path) -> None:
    src = tmp_path / "clip.bvh"
    src.write_bytes((SAMPLES / "cmu_131_01_short.bvh").read_bytes())
    proc = run("compress", src.name, "--method", "paper", "--report", "r.json", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    lines = proc.stderr.splitlines()
    assert any("Ratio = (F - Del) / F, the share of frames REMOVED" in ln for ln in lines)
    assert "no bound: --method paper does not limit the error" in proc.stderr
    still = [ln for ln in lines if "(still)" in ln and "%" in ln]
    assert still and all(ln.split()[-1].startswith("98") for ln in still), still  # 4/4/4 keys of 240
    average = next(ln for ln in lines if ln.startswith("Average"))
    everything = next(ln for ln in lines if ln.startswith("All joints"))
    assert float(average.split()[-1].rstrip("%")) < float(everything.split()[-1].rstrip("%"))
    paper = json.loads((tmp_path / "r.json").read_text())["animations"][0]["paper"]
    moving = [r for r in paper["rows"] if not r["still"]]
    assert paper["average"]["Del"] == pytest.approx(sum(r["Del"] for r in moving) / len(moving), rel=1e-5)
    assert paper["average_all"]["F"] == pytest.approx(240)
    shown = run("report", "r.json", cwd=tmp_path)
    assert shown.returncode == 0 and "All joints" in shown.stdout and "(still)" in shown.stdout


# ------------------------------------------------------------------------------------------------ 14.13 progress


def test_progress_on_a_single_file_shows_the_file_not_0_of_1(walk: Path, tmp_path: Path) -> None:
    """The real CLI on a pseudo-terminal: one file draws its name and time (and its stage), never ``0/1 0%``."""
    import pty
    import select

    master, slave = pty.openpty()
    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    proc = subprocess.Popen(
        [sys.executable, "-m", "kfusd", "compress", walk.name],
        cwd=tmp_path,
        env=env,
        stdin=subprocess.DEVNULL,
        stdout=subprocess.DEVNULL,
        stderr=slave,
    )
    os.close(slave)
    out = b""
    while True:
        ready, _, _ = select.select([master], [], [], 60)
        if not ready:
            break
        try:
            chunk = os.read(master, 65536)
        except OSError:
            break
        if not chunk:
            break
        out += chunk
    os.close(master)
    assert proc.wait(timeout=60) == 0
    text = out.decode(errors="replace")
    assert "walk.usda" in text and "keys" in text
    assert "0/1" not in text and " 0%" not in text
