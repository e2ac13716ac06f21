"""``kfusd compress IN -o OUT`` where OUT is another format, run through the real command line (``kfusd.cli.main``,
in-process; tests/test_cli.py runs the ``python -m kfusd`` entry point itself) (issue 14.2, 14.6).

Every input/output pair (glTF <-> USD .usda/.usdc/.usdz/.usd, BVH -> any, and the container changes within one
format) converts and thins, or is refused in one line: never a file whose bytes disagree with its name. Outputs
are opened with usd-core and pygltflib (and the Khronos validator); their joint positions, computed by UsdSkel and
by numpy forward kinematics on the glTF nodes, stay within the bound of the clip's own, at every frame.
"""

from __future__ import annotations

import json
import subprocess
import zipfile
from pathlib import Path

import numpy as np
import pytest
from builders.cli import kfusd_in_process
from builders.convert import GltfFile, describe, validate_gltf
from pxr import Usd, UsdGeom, UsdSkel

ROOT = Path(__file__).resolve().parents[1]
SAMPLES = ROOT / "samples"
FRAMES = 240
"""The samples are frames 0-239 of CMU 131_01 at 120 fps (samples/README.md)."""
BOUND_M = 0.001
"""kfusd's default bound is at most 1 mm (less on small skeletons); joint origins are among the points it bounds."""


def kfusd(*args: str | Path, cwd: Path) -> subprocess.CompletedProcess[str]:
    """``kfusd ARGS`` in ``cwd``, through ``kfusd.cli.main`` in this process (:func:`builders.cli.kfusd_in_process`:
    exit code, and stdout and stderr captured apart at the file-descriptor level, as ``python -m kfusd`` gives)."""
    return kfusd_in_process(*args, cwd=cwd)


def one_line_error(proc: subprocess.CompletedProcess[str], code: int) -> str:
    assert proc.returncode == code, proc.stderr
    assert "Traceback" not in proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, proc.stderr
    return lines[0]


def inputs(folder: Path) -> dict[str, Path]:
    """The sample clip in each input kind: .bvh, .glb, .usda from samples/, .gltf and .usdz made by kfusd convert."""
    out = {}
    for ext in (".bvh", ".glb", ".usda"):
        out[ext] = folder / f"clip{ext}"
        out[ext].write_bytes((SAMPLES / f"cmu_131_01_short{ext}").read_bytes())
    for ext in (".gltf", ".usdz"):
        out[ext] = folder / f"clip_{ext[1:]}{ext}"
        proc = kfusd("convert", out[".bvh"], out[ext], "--quiet", cwd=folder)
        assert proc.returncode == 0, proc.stderr
    return out


def assert_bytes_match_name(path: Path) -> None:
    """The file's bytes are what its extension says."""
    head = path.read_bytes()[:16]
    ext = path.suffix.lower()
    if ext == ".usda":
        assert head.startswith(b"#usda"), head
    elif ext == ".usdc":
        assert head.startswith(b"PXR-USDC"), head
    elif ext == ".usd":
        assert head.startswith((b"#usda", b"PXR-USDC")), head
    elif ext == ".usdz":
        assert zipfile.is_zipfile(path)
        with zipfile.ZipFile(path) as z:
            assert Path(z.namelist()[0]).suffix in (".usdc", ".usda")
    elif ext == ".glb":
        assert head.startswith(b"glTF"), head
    else:
        assert json.loads(path.read_text(encoding="utf-8"))["asset"]["version"] == "2.0"


def usd_positions(path: Path) -> np.ndarray:
    """Joint positions (FRAMES, J, 3) in metres in skeleton space, by UsdSkel, at time codes 0..FRAMES-1."""
    stage = Usd.Stage.Open(str(path))
    assert stage is not None
    skel_prim = next(p for p in stage.Traverse() if p.IsA(UsdSkel.Skeleton))
    root = skel_prim
    while root and not root.IsA(UsdSkel.Root):
        root = root.GetParent()
    cache = UsdSkel.Cache()
    cache.Populate(UsdSkel.Root(root), Usd.TraverseInstanceProxies())
    query = cache.GetSkelQuery(UsdSkel.Skeleton(skel_prim))
    assert stage.GetTimeCodesPerSecond() == 120.0
    mpu = float(UsdGeom.GetStageMetersPerUnit(stage))
    frames = [np.asarray(query.ComputeJointSkelTransforms(Usd.TimeCode(k)))[:, 3, :3] for k in range(FRAMES)]
    return np.asarray(frames) * mpu


def gltf_positions(path: Path) -> np.ndarray:
    """Joint world positions (FRAMES, J, 3) in metres of the first skin's joints, by pygltflib + numpy FK."""
    g = GltfFile(path)
    return g.world_positions(np.arange(FRAMES) / 120.0)[:, g.gltf.skins[0].joints]


def positions(path: Path) -> np.ndarray:
    return gltf_positions(path) if path.suffix.lower() in (".glb", ".gltf") else usd_positions(path)


# every pair: (input kind, output extension)
PAIRS = [
    (".glb", ".usda"),
    (".glb", ".usdc"),
    (".glb", ".usdz"),
    (".glb", ".usd"),
    (".glb", ".gltf"),
    (".gltf", ".usda"),
    (".gltf", ".glb"),
    (".usda", ".glb"),
    (".usda", ".gltf"),
    (".usda", ".usdc"),
    (".usdz", ".glb"),
    (".usdz", ".gltf"),
    (".bvh", ".usda"),
    (".bvh", ".usdc"),
    (".bvh", ".usdz"),
    (".bvh", ".usd"),
    (".bvh", ".glb"),
    (".bvh", ".gltf"),
]


@pytest.fixture(scope="module")
def sample_inputs(tmp_path_factory) -> dict[str, Path]:
    return inputs(tmp_path_factory.mktemp("inputs"))


@pytest.fixture(scope="module")
def reference(sample_inputs) -> np.ndarray:
    """The unthinned clip's joint positions, by UsdSkel from the sample .usda."""
    return usd_positions(sample_inputs[".usda"])


@pytest.fixture(scope="module")
def compressed(sample_inputs, tmp_path_factory):
    """``compressed(src, ext)``: ``kfusd compress SAMPLE{src} -o from_{src}{ext} --json --quiet``, run once per pair
    for the module (the conversion test and the validator test read the same outputs); returns the process
    result, the output path, and whether the input's bytes were left unchanged."""
    folder = tmp_path_factory.mktemp("compressed")
    done: dict[tuple[str, str], tuple[subprocess.CompletedProcess[str], Path, bool]] = {}

    def run(src: str, ext: str) -> tuple[subprocess.CompletedProcess[str], Path, bool]:
        if (src, ext) not in done:
            source = sample_inputs[src]
            before = source.read_bytes()
            where = folder / ext[1:]  # one folder per output kind: each output's report and .bin its own
            where.mkdir(exist_ok=True)
            out = where / f"from_{src[1:]}{ext}"
            proc = kfusd("compress", source, "-o", out, "--json", "--quiet", cwd=where)
            done[(src, ext)] = (proc, out, source.read_bytes() == before)
        return done[(src, ext)]

    return run


@pytest.mark.parametrize(("src", "ext"), PAIRS, ids=[f"{a[1:]}->{b[1:]}" for a, b in PAIRS])
def test_compress_to_another_format_converts_and_thins(compressed, reference, src, ext):
    proc, out, untouched = compressed(src, ext)
    assert proc.returncode == 0, proc.stderr
    row = json.loads(proc.stdout)["results"][0]
    assert row["output"] == str(out)
    assert row["keys_after"] < row["keys_before"]  # thinned, not just copied
    assert untouched
    assert_bytes_match_name(out)
    moved = np.linalg.norm(positions(out) - reference, axis=-1)
    assert moved.max() <= BOUND_M * 1.0001, moved.max()
    assert moved.max() > 0  # keys were removed: not the unthinned clip


@pytest.mark.parametrize("ext", [".glb", ".gltf"])
def test_gltf_outputs_of_other_formats_pass_the_khronos_validator(compressed, node_modules, tmp_path, ext):
    outs = []
    for src in (".bvh", ".usda", ".usdz"):
        proc, out, _ = compressed(src, ext)  # the outputs the conversion test checks (the same command and options)
        assert proc.returncode == 0, proc.stderr
        outs.append(out)
    for name, issues in validate_gltf(node_modules, outs, tmp_path).items():
        assert issues["numErrors"] == 0 and issues["numWarnings"] == 0, f"{name}: {describe(issues)}"


@pytest.mark.corpus
def test_cesium_man_glb_to_usda_is_a_usd_stage(corpus, tmp_path):
    """The issue's case: ``kfusd compress CesiumMan.glb -o out.usda`` wrote glTF bytes into a .usda (exit 0)."""
    src = tmp_path / "CesiumMan.glb"
    src.write_bytes((corpus / "gltf" / "CesiumMan.glb").read_bytes())
    proc = kfusd("compress", src, "-o", "out.usda", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    out = tmp_path / "out.usda"
    assert_bytes_match_name(out)
    stage = Usd.Stage.Open(str(out))
    assert stage is not None
    anims = [p for p in stage.Traverse() if p.IsA(UsdSkel.Animation)]
    assert len(anims) == 1 and len(UsdSkel.Animation(anims[0]).GetJointsAttr().Get()) > 0
    assert "converted gltf to usd" in proc.stderr  # the summary says what a conversion leaves out


@pytest.mark.parametrize("src", [".bvh", ".glb", ".usda"])
def test_compress_to_bvh_is_bad_usage_in_one_line(sample_inputs, tmp_path, src):
    """``compress clip.bvh -o out.bvh`` was an internal error (exit 3): kfusd reads BVH but does not write it."""
    proc = kfusd("compress", sample_inputs[src], "-o", "out.bvh", cwd=tmp_path)
    line = one_line_error(proc, 2)
    assert "does not write BVH" in line and ".usda" in line and ".glb" in line
    assert not (tmp_path / "out.bvh").exists()
    assert not list(tmp_path.glob("out*"))


def test_compress_to_an_unknown_extension_is_bad_usage_in_one_line(sample_inputs, tmp_path):
    proc = kfusd("compress", sample_inputs[".glb"], "-o", "out.fbx", cwd=tmp_path)
    line = one_line_error(proc, 2)
    assert "out.fbx" in line and ".usda" in line
    assert not list(tmp_path.glob("out*"))


# ------------------------------------------------------------------------------------- BVH's default output (14.8)


def test_compress_bvh_without_output_writes_usd_beside_it_and_says_where(tmp_path):
    """``compress clip.bvh`` with no -o wrote only a report: it writes clip.kf.usda (and its report)."""
    (tmp_path / "clip.bvh").write_bytes((SAMPLES / "cmu_131_01_short.bvh").read_bytes())
    proc = kfusd("compress", "clip.bvh", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    out = tmp_path / "clip.kf.usda"
    assert "clip.bvh -> clip.kf.usda" in proc.stderr
    assert_bytes_match_name(out)
    moved = np.linalg.norm(usd_positions(out) - usd_positions(SAMPLES / "cmu_131_01_short.usda"), axis=-1)
    assert 0 < moved.max() <= BOUND_M * 1.0001
    report = json.loads((tmp_path / "clip.kf.report.json").read_text())
    assert Path(report["output"]["path"]).name == "clip.kf.usda"
    assert report["keys_after"] < report["keys_before"]
    assert "replaced" not in proc.stderr


def test_a_second_run_says_it_replaced_the_earlier_output(tmp_path):
    (tmp_path / "clip.bvh").write_bytes((SAMPLES / "cmu_131_01_short.bvh").read_bytes())
    assert kfusd("compress", "clip.bvh", cwd=tmp_path).returncode == 0
    first = (tmp_path / "clip.kf.usda").read_bytes()
    proc = kfusd("compress", "clip.bvh", "--max-error", "3mm", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert f"replaced {Path('clip.kf.usda')}" in proc.stderr
    assert (tmp_path / "clip.kf.usda").read_bytes() != first
    proc = kfusd("compress", "clip.bvh", "-o", "clip.kf.usda", "--dry-run", cwd=tmp_path)
    assert "would replace" in proc.stderr


def _one_stem_runs(tmp_path: Path) -> None:
    for ext in (".bvh", ".usda"):
        (tmp_path / f"clip{ext}").write_bytes((SAMPLES / f"cmu_131_01_short{ext}").read_bytes())
    for name in ("clip.usda", "clip.bvh"):
        proc = kfusd("compress", name, cwd=tmp_path)
        assert proc.returncode == 0, proc.stderr
        assert "replaced" not in proc.stderr


def test_bvh_and_usd_of_one_stem_do_not_replace_each_others_outputs(tmp_path):
    _one_stem_runs(tmp_path)
    assert (tmp_path / "clip.kf.usda").is_file() and (tmp_path / "clip.bvh.kf.usda").is_file()
    assert prior_of(tmp_path / "clip.kf.usda")["sample_rate_hz"] == 120.0
    usd = json.loads((tmp_path / "clip.kf.report.json").read_text())
    assert Path(usd["output"]["path"]).name in ("clip.kf.usda", "clip.bvh.kf.usda")


def test_bvh_and_usd_of_one_stem_do_not_replace_each_others_reports(tmp_path):
    _one_stem_runs(tmp_path)
    assert {p.name for p in tmp_path.glob("*.kf.*")} == {
        "clip.kf.usda",
        "clip.kf.report.json",
        "clip.bvh.kf.usda",
        "clip.bvh.kf.report.json",
    }
    usd = json.loads((tmp_path / "clip.kf.report.json").read_text())
    bvh = json.loads((tmp_path / "clip.bvh.kf.report.json").read_text())
    assert Path(usd["input"]["path"]).name == "clip.usda" and Path(bvh["input"]["path"]).name == "clip.bvh"


# ------------------------------------------------------------------------- provenance of converted outputs (14.3)


def prior_of(path: Path) -> dict | None:
    """The provenance kfusd recorded in a file: glTF ``animations[0].extras.kfusd``, USD ``customData["kfusd"]``."""
    if path.suffix.lower() in (".glb", ".gltf"):
        extras = GltfFile(path).gltf.animations[0].extras or {}
        return extras.get("kfusd")
    stage = Usd.Stage.Open(str(path))
    anim = next(p for p in stage.Traverse() if p.IsA(UsdSkel.Animation))
    value = anim.GetCustomDataByKey("kfusd")
    return dict(value) if value is not None else None


def check_row(*args: str | Path, cwd: Path) -> tuple[int, dict]:
    proc = kfusd("check", *args, "--json", cwd=cwd)
    assert proc.returncode in (0, 1), proc.stderr
    return proc.returncode, json.loads(proc.stdout)["results"][0]


@pytest.mark.parametrize("ext", [".glb", ".usda"])
def test_three_re_compressions_of_a_bvh_sourced_output_stay_within_the_bound(sample_inputs, compressed, tmp_path, ext):
    """The issue's chain: ``compress clip.bvh -o a.glb``, then a -> b -> c; ``check c --against clip.bvh`` said
    1.34 mm over a 1 mm budget (the converted outputs carried no provenance, so each pass spent 1 mm again)."""
    bvh = sample_inputs[".bvh"]
    proc, first, _ = compressed(".bvh", ext)  # compress clip.bvh -o a{ext}, shared with the tests above
    assert proc.returncode == 0, proc.stderr
    names = [first] + [tmp_path / f"{x}{ext}" for x in "bc"]
    prior = prior_of(names[0])
    assert prior is not None and 0 < prior["error_m"] <= prior["max_error_m"] <= BOUND_M
    assert prior["sample_rate_hz"] == pytest.approx(120.0, rel=1e-4)
    for a, b in zip(names, names[1:], strict=False):
        proc = kfusd("compress", a, "-o", b, "-q", cwd=tmp_path)
        assert proc.returncode == 0, proc.stderr
    code, row = check_row(names[2], "--against", bvh, cwd=tmp_path)
    assert code == 0, row["reason"]
    assert row["max_error_m"] <= BOUND_M
    assert prior_of(names[2])["error_m"] <= BOUND_M


@pytest.fixture(scope="module")
def converted(sample_inputs, tmp_path_factory):
    """``converted(src, ext)``: ``kfusd convert SAMPLE{src} from_{src}{ext}``, run once per pair for the module;
    returns the process result and the output path."""
    folder = tmp_path_factory.mktemp("converted")
    done: dict[tuple[str, str], tuple[subprocess.CompletedProcess[str], Path]] = {}

    def run(src: str, ext: str) -> tuple[subprocess.CompletedProcess[str], Path]:
        if (src, ext) not in done:
            where = folder / ext[1:]  # one folder per output kind: each output's .bin its own
            where.mkdir(exist_ok=True)
            out = where / f"from_{src[1:]}{ext}"
            done[(src, ext)] = (kfusd("convert", sample_inputs[src], out, cwd=where), out)
        return done[(src, ext)]

    return run


@pytest.mark.parametrize("ext", [".glb", ".usda", ".usdz"])
def test_kfusd_convert_outputs_carry_provenance_with_zero_spent(sample_inputs, converted, tmp_path, ext):
    """A lossless conversion records error ~0 (float32 storage) and the original's rate, so that compressing
    the converted file later measures at the original's frames and spends the whole bound only once."""
    proc, out = converted(".bvh", ext)  # shared with the check --against test below
    assert proc.returncode == 0, proc.stderr
    prior = prior_of(out)
    assert prior is not None
    assert prior["error_m"] < 1e-6 and prior.get("max_error_m") is None
    assert prior["sample_rate_hz"] == pytest.approx(120.0, rel=1e-4)
    thinned = tmp_path / f"v{ext}"
    # --bound joints: `check --against` a source of another format (BVH, no mesh) measures joints and virtual
    # points; the converted file's bone mesh would otherwise be what compress bounds (see docs/pipeline.md)
    proc = kfusd("compress", out, "-o", thinned, "-q", "--bound", "joints", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert prior_of(thinned)["error_m"] <= BOUND_M
    code, row = check_row(thinned, "--against", sample_inputs[".bvh"], cwd=tmp_path)
    assert code == 0 and row["max_error_m"] <= BOUND_M, row["reason"]


@pytest.mark.corpus
def test_the_issue_chain_on_the_whole_cmu_clip(corpus, tmp_path):
    (tmp_path / "clip.bvh").write_bytes((corpus / "bvh" / "cmu_131_01.bvh").read_bytes())
    for src, dest in (("clip.bvh", "a.glb"), ("a.glb", "b.glb"), ("b.glb", "c.glb")):
        proc = kfusd("compress", src, "-o", dest, "-q", cwd=tmp_path)
        assert proc.returncode == 0, proc.stderr
    code, row = check_row("c.glb", "--against", "clip.bvh", cwd=tmp_path)
    assert code == 0 and row["max_error_m"] <= BOUND_M, row["reason"]


# ------------------------------------------------------------------------------- check across formats (14.4)

CONVERSIONS = [
    (".bvh", ".usda"),
    (".bvh", ".usdc"),
    (".bvh", ".usdz"),
    (".bvh", ".glb"),
    (".bvh", ".gltf"),
    (".glb", ".usda"),
    (".glb", ".usdz"),
    (".usda", ".glb"),
    (".usda", ".gltf"),
    (".usdz", ".glb"),
]


@pytest.mark.parametrize(("src", "ext"), CONVERSIONS, ids=[f"{a[1:]}->{b[1:]}" for a, b in CONVERSIONS])
def test_check_against_the_source_passes_for_an_unthinned_conversion(sample_inputs, converted, tmp_path, src, ext):
    """``check --against clip.bvh`` always failed ("lacks 32 tracks", "not in cmu_131_01.bvh")."""
    proc, out = converted(src, ext)
    assert proc.returncode == 0, proc.stderr
    code, row = check_row(out, "--against", sample_inputs[src], cwd=tmp_path)
    assert code == 0, row["reason"]
    assert row["max_error_m"] < 1e-5  # float32 storage only


def test_check_matches_a_round_trip_through_another_format(sample_inputs, tmp_path):
    """glTF -> USD -> glTF: one format, other track ids; matched the way convert names joints."""
    assert kfusd("convert", sample_inputs[".glb"], "mid.usda", cwd=tmp_path).returncode == 0
    assert kfusd("convert", "mid.usda", "back.glb", cwd=tmp_path).returncode == 0
    code, row = check_row("back.glb", "--against", sample_inputs[".glb"], cwd=tmp_path)
    # within the budget, not ~0: the sample .glb keeps the BVH's times (frame k at k * 0.0083333 s), the USD in
    # between plays frame k at k / 120 s, so back.glb runs 4 ppm faster (8 us at the end; a thumb flicks there)
    assert code == 0 and row["max_error_m"] < BOUND_M, row["reason"]
    code, row = check_row("back.glb", "--against", "mid.usda", cwd=tmp_path)
    assert code == 0 and row["max_error_m"] < 1e-5, row["reason"]


@pytest.mark.parametrize(("src", "ext"), [(".bvh", ".glb"), (".bvh", ".usda"), (".glb", ".usdc"), (".usda", ".glb")])
def test_check_of_a_thinned_conversion_reports_the_error_compress_measured(
    sample_inputs, compressed, tmp_path, src, ext
):
    proc, out, _ = compressed(src, ext)  # kfusd compress SAMPLE -o OUT --json -q, shared with the tests above
    assert proc.returncode == 0, proc.stderr
    measured = json.loads(proc.stdout)["results"][0]["max_error_m"]
    code, row = check_row(out, "--against", sample_inputs[src], cwd=tmp_path)
    assert code == 0, row["reason"]
    report = json.loads(out.with_name(out.stem + ".report.json").read_text())
    storage = [a["storage"] for a in report["animations"] if a["storage"] is not None]
    if storage:  # a quantized glTF: compress reports reduction + the quantization's deviation, an upper bound
        deviation = max(s["deviation_mm"] for s in storage) / 1e3
        assert measured - 2 * deviation - 1e-9 <= row["max_error_m"] <= measured * 1.02
    else:
        assert row["max_error_m"] == pytest.approx(measured, rel=0.02)
    code, row = check_row(out, "--against", sample_inputs[src], "--max-error", "0.3mm", cwd=tmp_path)
    assert code == 1
    assert "over the 0.3 mm budget" in row["reason"] and " at t=" in row["reason"]


def test_check_against_another_clip_fails_in_one_line(sample_inputs, tmp_path):
    from builders.convert import make_bvh

    (tmp_path / "other.bvh").write_text(make_bvh())
    assert kfusd("convert", sample_inputs[".bvh"], "out.glb", cwd=tmp_path).returncode == 0
    proc = kfusd("check", "out.glb", "--against", "other.bvh", cwd=tmp_path)
    line = one_line_error(proc, 1)
    assert "is not a conversion of other.bvh" in line
