"""Hostile input, second round (issue 19): crafted files a pipeline might be handed. Each test runs the real
command line on files built in ``tmp_path``: in a subprocess (``robustness_helpers.kfusd``) where a hang or a memory
or file-size limit is the point, else in-process (``builders.cli.kfusd_in_process``, the same code; an environment
variable kfusd reads when a file is opened, such as KFUSD_ALLOW_OUTSIDE, set with monkeypatch).

Classes: units and rates (19.1), hangs on FIFOs and devices, quadratic time (19.3), memory out of proportion
(19.4), reader-side internal errors (19.5), USD outside the input's folder (19.8)."""

from __future__ import annotations

import os
import re
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from builders.cli import kfusd_in_process
from builders.gltf import Builder
from robustness_helpers import (
    MEMORY_LIMIT_BYTES,
    Batch,
    _usd_character,
    assert_one_line_error,
    kfusd,
    refused,
    small_gltf_doc,
    tree,
    write_gltf,
)

ALLOW = "KFUSD_ALLOW_OUTSIDE"

# --------------------------------------------------------------------------------------------- 19.1 units


def _with_metadata(path: Path, key: str, value: str) -> Path:
    text, n = re.subn(rf"\b{key} = \S+", f"{key} = {value}", path.read_text(), count=1)
    assert n == 1
    path.write_text(text)
    return path


@pytest.mark.parametrize("value", ["-1", "0", "nan", "inf", "-0.01", "1e-320"])
def test_meters_per_unit_not_positive_and_finite_is_refused_by_compress_and_convert(tmp_path: Path, value: str) -> None:
    """metersPerUnit -1 used to exit 0 with a 22 degree rotation thinned away ("max -0 mm, within tolerance"),
    and ``convert`` to glb mirrored the skeleton; 0, NaN and inf were internal errors (exit 3)."""
    _with_metadata(_usd_character(tmp_path / "char.usda", n_frames=24), "metersPerUnit", value)
    refused(tmp_path, "char.usda", "metersPerUnit", in_process=True)
    refused(tmp_path, "char.usda", "metersPerUnit", args=("--max-error", "50mm"), in_process=True)
    before = tree(tmp_path)
    proc = kfusd_in_process("convert", "char.usda", "char.glb", cwd=tmp_path)
    assert_one_line_error(proc, 2, "char.usda", "metersPerUnit")
    assert tree(tmp_path) == before


def test_a_sublayer_with_a_zero_time_rate_is_refused_naming_the_layer(tmp_path: Path) -> None:
    """A layer's own timeCodesPerSecond scales the time of what it brings in: it must be positive too."""
    _with_metadata(_usd_character(tmp_path / "anim.usda"), "timeCodesPerSecond", "0")
    shot = "#usda 1.0\n(\n    subLayers = [@./anim.usda@]\n    timeCodesPerSecond = 60\n)\n"
    (tmp_path / "shot.usda").write_text(shot)
    refused(tmp_path, "shot.usda", "timeCodesPerSecond 0.0", "anim.usda", in_process=True)


def test_ordinary_units_still_pass(tmp_path: Path) -> None:
    for value in ("1", "0.01", "1e-9", "1e9"):
        _with_metadata(_usd_character(tmp_path / "char.usda"), "metersPerUnit", value)
        proc = kfusd_in_process("compress", "char.usda", "--dry-run", cwd=tmp_path)
        assert proc.returncode == 0, (value, proc.stderr)
        assert "RuntimeWarning" not in proc.stderr, proc.stderr


# --------------------------------------------------------------------------------------------- 19.3 hangs

HANG_TIMEOUT = 60
"""Seconds a run may take before the test calls it a hang (a FIFO with no writer blocks forever)."""


def _no_hang(*args: str, cwd: Path, code: int = 2, **needles_env: object) -> str:
    proc = kfusd(*args, cwd=cwd, timeout=HANG_TIMEOUT, **needles_env)  # TimeoutExpired: the regression hangs
    return assert_one_line_error(proc, code)


def _usd_with_arc(folder: Path, arc: str, target: str, name: str = "shot.usda") -> str:
    """A root layer bringing in ``target`` by a sublayer, a reference, a payload or a reference in an unselected
    variant. Built with Sdf only: composing it here would open ``target`` in the test process."""
    from pxr import Sdf

    layer = Sdf.Layer.CreateNew(str(folder / name))
    if arc == "sublayer":
        layer.subLayerPaths.append(target)
    else:
        prim = Sdf.CreatePrimInLayer(layer, "/Prop")
        prim.specifier = Sdf.SpecifierDef
        if arc == "reference":
            prim.referenceList.Prepend(Sdf.Reference(target))
        elif arc == "payload":
            prim.payloadList.Prepend(Sdf.Payload(target))
        else:  # in a variant that is not selected: USD would open it once someone selects it
            vset = Sdf.VariantSetSpec(prim, "look")
            Sdf.VariantSpec(vset, "plain")
            fancy = Sdf.VariantSpec(vset, "fancy")
            fancy.primSpec.referenceList.Prepend(Sdf.Reference(target))
            prim.variantSetNameList.Prepend("look")
            prim.variantSelections["look"] = "plain"
    layer.Save()
    return name


@pytest.mark.parametrize("suffix", [".glb", ".gltf", ".bvh", ".usda", ".usdc", ".usdz"])
def test_a_fifo_as_the_input_is_refused_without_blocking(tmp_path: Path, suffix: str) -> None:
    os.mkfifo(tmp_path / f"in{suffix}")
    for command in (("compress", f"in{suffix}"), ("inspect", f"in{suffix}")):
        line = _no_hang(*command, cwd=tmp_path)
        assert f"in{suffix}" in line and "FIFO" in line, line


@pytest.mark.parametrize("suffix", [".glb", ".bvh", ".usdc"])
def test_a_symlink_to_dev_zero_as_the_input_is_refused(tmp_path: Path, suffix: str) -> None:
    """/dev/zero passes a size check at 0 bytes and never ends: it used to be read to 3.7 GB."""
    os.symlink("/dev/zero", tmp_path / f"zero{suffix}")
    line = _no_hang("compress", f"zero{suffix}", cwd=tmp_path, memory_limit=MEMORY_LIMIT_BYTES)
    assert "character device" in line, line


def test_a_fifo_as_a_gltf_buffer_is_refused_without_blocking(tmp_path: Path) -> None:
    doc, blob = small_gltf_doc()
    write_gltf(tmp_path / "scene.gltf", doc, blob, uri="pipe.bin")
    os.mkfifo(tmp_path / "pipe.bin")
    for command in ("compress", "inspect"):
        line = _no_hang(command, "scene.gltf", cwd=tmp_path)
        assert "buffer 0" in line and "FIFO" in line, line


@pytest.mark.parametrize("arc", ["sublayer", "reference", "payload", "variant"])
def test_a_fifo_as_a_usd_layer_is_refused_before_usd_opens_it(tmp_path: Path, arc: str) -> None:
    os.mkfifo(tmp_path / "pipe.usda")
    name = _usd_with_arc(tmp_path, arc, "./pipe.usda")
    for command in ("compress", "inspect"):
        line = _no_hang(command, name, cwd=tmp_path)
        assert "@./pipe.usda@" in line and "FIFO" in line, line


def test_a_device_inside_the_folder_as_a_usd_layer_is_refused(tmp_path: Path) -> None:
    os.symlink("/dev/zero", tmp_path / "zero.usda")
    line = _no_hang("compress", _usd_with_arc(tmp_path, "reference", "./zero.usda"), cwd=tmp_path)
    assert "@./zero.usda@" in line, line
    line = _no_hang("compress", _usd_with_arc(tmp_path, "reference", "./zero.usda"), cwd=tmp_path, env={ALLOW: "1"})
    assert "character device" in line, line


# --------------------------------------------------------------------------------------------- 19.8 outside


@pytest.fixture
def outside_layer(tmp_path: Path) -> tuple[Path, Path]:
    """(the input's folder, a real animation layer outside it)."""
    (tmp_path / "elsewhere").mkdir()
    (tmp_path / "shot").mkdir()
    return tmp_path / "shot", _usd_character(tmp_path / "elsewhere" / "anim.usda")


@pytest.mark.parametrize("arc", ["sublayer", "reference", "payload", "variant"])
@pytest.mark.parametrize("how", ["absolute", "dotdot", "symlink"])
def test_a_usd_layer_outside_the_input_folder_is_refused_by_default(
    outside_layer: tuple[Path, Path], arc: str, how: str
) -> None:
    """It used to be read, and its thinned copy written into the output folder."""
    folder, anim = outside_layer
    if how == "absolute":
        target = str(anim)
    elif how == "dotdot":
        target = "../elsewhere/anim.usda"
    else:
        os.symlink(anim, folder / "link.usda")
        target = "./link.usda"
    name = _usd_with_arc(folder, arc, target)
    before, outside_before = tree(folder), tree(anim.parent)
    line = refused(folder, name, "outside the input's folder", f"@{target}@", ALLOW, in_process=True)
    assert tree(folder) == before and tree(anim.parent) == outside_before, line


def test_kfusd_allow_outside_lets_a_usd_input_use_outside_layers(
    outside_layer: tuple[Path, Path], monkeypatch: pytest.MonkeyPatch
) -> None:
    folder, anim = outside_layer
    name = _usd_with_arc(folder, "sublayer", str(anim))
    monkeypatch.setenv(ALLOW, "1")  # read from os.environ when the stage is opened (kfusd.io.usd_read)
    proc = kfusd_in_process("compress", name, cwd=folder)
    assert proc.returncode == 0, proc.stderr
    assert (folder / "shot.kf.usda").is_file() and (folder / "shot.kf.anim.usda").is_file()  # <output>.<layer>
    assert sorted(p.name for p in anim.parent.iterdir()) == ["anim.usda"]  # no copy beside the outside layer


def test_layers_in_subfolders_of_the_input_folder_are_fine(tmp_path: Path) -> None:
    (tmp_path / "anim").mkdir()
    _usd_character(tmp_path / "anim" / "walk.usda")
    name = _usd_with_arc(tmp_path, "sublayer", "./anim/walk.usda")
    proc = kfusd_in_process("compress", name, "--dry-run", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr


def test_api_keyword_overrides_the_environment(outside_layer: tuple[Path, Path], monkeypatch) -> None:
    from kfusd.errors import InputError
    from kfusd.io.usd_read import open_stage

    folder, anim = outside_layer
    name = _usd_with_arc(folder, "reference", str(anim))
    monkeypatch.delenv(ALLOW, raising=False)
    with pytest.raises(InputError, match="outside the input's folder"):
        open_stage(folder / name)
    stage, _ = open_stage(folder / name, allow_outside=True)
    assert stage.GetPrimAtPath("/Prop")


# --------------------------------------------------------------------------------------------- 19.4 memory


def test_a_bin_much_longer_than_its_byte_length_is_read_only_as_far_as_declared(tmp_path: Path) -> None:
    """The whole .bin used to be read whatever byteLength said (2.1 GB for a 1.8 KB buffer). A 3 GiB sparse
    .bin behind a small byteLength now reads in a process limited to 1 GiB of address space."""
    doc, blob = small_gltf_doc()
    write_gltf(tmp_path / "scene.gltf", doc, blob)
    with (tmp_path / "scene.bin").open("r+b") as f:
        f.truncate(3 * 2**30)
    proc = kfusd("compress", "scene.gltf", "--dry-run", cwd=tmp_path, memory_limit=MEMORY_LIMIT_BYTES)
    assert proc.returncode == 0, proc.stderr


def test_a_bin_shorter_than_its_byte_length_is_refused(tmp_path: Path) -> None:
    doc, blob = small_gltf_doc()
    write_gltf(tmp_path / "scene.gltf", doc, blob)
    (tmp_path / "scene.bin").write_bytes(bytes(blob)[:-8])
    refused(tmp_path, "scene.gltf", "buffer 0", f"byteLength is {len(blob)}", in_process=True)


def _shared_accessor_gltf(path: Path, samplers: int, keys: int, own_outputs: bool = False) -> Path:
    """``samplers`` translation samplers on one node's children; all share one ``keys``-key time accessor and
    (unless ``own_outputs``: each its own, zero-filled, so the file stays small) one output accessor."""
    values = np.zeros((keys, 3), "<f4")
    values[:, 0] = np.sin(np.arange(keys) / 7.0)
    b = Builder(extras=None)
    times = b.accessor((np.arange(keys) / 30.0).astype("<f4"), bounds=True)
    shared = b.accessor(values, type="VEC3")
    outputs = []
    for _ in range(samplers):
        if own_outputs:
            b.doc["accessors"].append({"componentType": 5126, "count": keys, "type": "VEC3"})  # no view: all zeros
            outputs.append(len(b.doc["accessors"]) - 1)
        else:
            outputs.append(shared)
    b.doc["scenes"] = [{"nodes": [0]}]
    b.doc["nodes"] = [{"name": "root", "children": list(range(1, samplers + 1))}]
    b.doc["nodes"] += [{"name": f"n{i}"} for i in range(samplers)]
    b.doc["animations"] = [
        {
            "samplers": [{"input": times, "output": o} for o in outputs],
            "channels": [{"sampler": s, "target": {"node": s + 1, "path": "translation"}} for s in range(samplers)],
        }
    ]
    return b.write(path)


def test_samplers_sharing_one_accessor_decode_it_once(tmp_path: Path) -> None:
    """300 samplers sharing one 1M-key accessor reached 3.7 GB: each decoded its own copy. Scaled down: 300
    samplers sharing a 100k-key accessor (1.6 MB of data) read in a process limited to 1.5 GiB (measured: 0.57 GB
    peak RSS; before: out of memory). What is left is Clip.sample_times concatenating every track's times (core)."""
    _shared_accessor_gltf(tmp_path / "shared.glb", samplers=300, keys=100_000)
    proc = kfusd("inspect", "shared.glb", cwd=tmp_path, memory_limit=3 * 2**29)
    assert proc.returncode == 0, proc.stderr


def test_the_accessor_memory_budget_is_cumulative_over_the_document(tmp_path: Path) -> None:
    """Ten outputs of 1M keys each (72 MB planned each, all zeros: the file is 16 MB) pass a 300 MB budget one by
    one, not together."""
    _shared_accessor_gltf(tmp_path / "many.glb", samplers=10, keys=1_000_000, own_outputs=True)
    before = tree(tmp_path)
    proc = kfusd("inspect", "many.glb", cwd=tmp_path, env={"KFUSD_MAX_MEMORY": "300MB"})
    assert_one_line_error(proc, 2, "many.glb", "needs about", "with the document's other accessors")
    assert tree(tmp_path) == before


def _usdz_with_member(folder: Path, member: bytes, compress: int) -> Path:
    """A real usdz (its root layer stored first) with one more member ``junk.bin`` stored or deflated."""
    import zipfile

    layer = _usd_character(folder / "root.usdc").read_bytes()
    (folder / "root.usdc").unlink()
    path = folder / "char.usdz"
    with zipfile.ZipFile(path, "w") as z:
        z.writestr(zipfile.ZipInfo("root.usdc"), layer, compress_type=zipfile.ZIP_STORED)
        z.writestr(zipfile.ZipInfo("junk.bin"), member, compress_type=compress)
    return path


def test_a_zip_bomb_member_in_a_usdz_is_refused_before_it_is_inflated(tmp_path: Path) -> None:
    """A 1 MB usdz with a 1 GiB deflated member USD never reads used 2.2 GB and wrote a 1.07 GB output. Scaled
    down: 256 MiB of zeros deflated to 256 KB (ratio ~1000), under a 1 GiB address-space limit."""
    import zipfile

    _usdz_with_member(tmp_path, bytes(256 * 2**20), zipfile.ZIP_DEFLATED)
    refused(tmp_path, "char.usdz", "junk.bin", "zip bomb", memory_limit=MEMORY_LIMIT_BYTES)


def test_a_usdz_member_claiming_more_than_the_package_holds_is_refused(tmp_path: Path) -> None:
    import zipfile

    path = _usdz_with_member(tmp_path, b"x" * 4096, zipfile.ZIP_STORED)
    with zipfile.ZipFile(path) as z:
        info = z.getinfo("junk.bin")
    data = bytearray(path.read_bytes())
    central = data.rfind(b"PK\x01\x02" + data[data.rfind(b"PK\x01\x02") + 4 : data.rfind(b"PK\x01\x02") + 4])
    assert central > 0 and info.file_size == 4096
    at = data.rfind(b"PK\x01\x02")  # the last central directory entry is junk.bin's
    data[at + 20 : at + 28] = (2**31).to_bytes(4, "little") * 2  # compressed and uncompressed sizes
    path.write_bytes(bytes(data))
    refused(tmp_path, "char.usdz", "junk.bin", in_process=True)


def test_a_usdz_with_a_modestly_compressed_member_is_still_repackaged(tmp_path: Path) -> None:
    import zipfile

    text = b"".join(f"line {i} {i * i}\n".encode() for i in range(2000))
    _usdz_with_member(tmp_path, text, zipfile.ZIP_DEFLATED)
    proc = kfusd_in_process("compress", "char.usdz", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    with zipfile.ZipFile(tmp_path / "char.kf.usdz") as z:
        assert z.read("junk.bin") == text


# --------------------------------------------------------------------------------------------- 19.5 exit 2


def _gltf_edit(edit: Callable[[dict], None], name: str = "bad.gltf") -> Callable[[Path], str]:
    def build(folder: Path) -> str:
        doc, blob = small_gltf_doc()
        edit(doc)
        write_gltf(folder / name, doc, blob)
        return name

    return build


def _one_key_cubic(doc: dict) -> None:
    doc["animations"][0]["samplers"][0]["interpolation"] = "CUBICSPLINE"
    doc["accessors"][0]["count"], doc["accessors"][1]["count"], doc["accessors"][2]["count"] = 1, 3, 1


def _deep_extras(where: str) -> Callable[[dict], None]:
    def edit(doc: dict) -> None:
        deep: dict = {}
        cur = deep
        for _ in range(700):
            cur["a"] = {}
            cur = cur["a"]
        target = doc if where == "root" else doc["animations"][0]
        target["extras"] = deep

    return edit


def _name(where: str, value: str) -> Callable[[dict], None]:
    def edit(doc: dict) -> None:
        (doc["nodes"][1] if where == "node" else doc["animations"][0])["name"] = value

    return edit


def _literal(folder: Path) -> str:
    doc, blob = small_gltf_doc()
    write_gltf(folder / "big.gltf", doc, blob)
    text = (folder / "big.gltf").read_text()
    text, n = re.subn(r'("translation": \[\s*)0\.0', r"\g<1>1e400", text, count=1)
    assert n == 1
    (folder / "big.gltf").write_text(text)
    return "big.gltf"


def _long_uri(folder: Path) -> str:
    doc, blob = small_gltf_doc()
    write_gltf(folder / "long.gltf", doc, blob, uri="a" * 5000 + ".bin")
    return "long.gltf"


def _uri_loop(folder: Path) -> str:
    doc, blob = small_gltf_doc()
    write_gltf(folder / "loop.gltf", doc, blob, uri="loop.bin")
    os.symlink("loop2.bin", folder / "loop.bin")
    os.symlink("loop.bin", folder / "loop2.bin")
    return "loop.gltf"


def _usd_rotations_as(type_text: str) -> Callable[[Path], str]:
    def build(folder: Path) -> str:
        path = _usd_character(folder / "char.usda")
        text = path.read_text()
        if type_text == "float":
            text, n = re.subn(
                r"quatf\[\] rotations\.timeSamples = \{.*?\n\s*\}",
                "float rotations.timeSamples = {0: 1}",
                text,
                count=1,
                flags=re.S,
            )
        else:
            text, n = re.subn(r"quatf\[\] rotations", f"{type_text} rotations", text, count=1)
        assert n == 1
        path.write_text(text)
        return path.name

    return build


EXIT_2_CASES: dict[str, tuple[Callable[[Path], str], tuple[str, ...]]] = {
    "CUBICSPLINE with one key": (_gltf_edit(_one_key_cubic), ("CUBICSPLINE needs at least 2 keys",)),
    "5000-character buffer URI": (_long_uri, ("buffer 0", "longer than")),
    "symlink loop as a buffer URI": (_uri_loop, ("buffer 0", "symlink loop")),
    "700-deep extras at the root": (_gltf_edit(_deep_extras("root")), ("nests deeper than",)),
    "700-deep extras on an animation": (_gltf_edit(_deep_extras("animation")), ("nests deeper than",)),
    "the literal 1e400": (_literal, ("1e400",)),
    "lone surrogate in a node name": (_gltf_edit(_name("node", "\ud800")), ("lone surrogate",)),
    "lone surrogate in an animation name": (_gltf_edit(_name("animation", "walk\udc00")), ("lone surrogate",)),
    "float rotations in USD": (_usd_rotations_as("float"), ("rotations is float", "quatf[]")),
    "float[] rotations in USD": (_usd_rotations_as("float[]"), ("rotations",)),  # tuples: a parse error
    "float4[] rotations in USD": (_usd_rotations_as("float4[]"), ("rotations is float4[]",)),
}


@pytest.fixture(scope="module")
def exit_2_batch(tmp_path_factory: pytest.TempPathFactory) -> Batch:
    batch = Batch(tmp_path_factory.mktemp("exit2"))
    for case, (build, needles) in EXIT_2_CASES.items():
        batch.add(case, lambda folder, build=build, needles=needles: (build(folder), needles))
    return batch.run()


@pytest.mark.parametrize("case", list(EXIT_2_CASES))
def test_reader_internal_errors_are_now_one_line_refusals(exit_2_batch: Batch, case: str) -> None:
    """Each of these was an internal error (exit 3, "RecursionError", "UnicodeEncodeError", "TypeError")."""
    exit_2_batch.check(case)


def test_the_exit_2_batch_prints_nothing_but_the_errors(exit_2_batch: Batch) -> None:
    exit_2_batch.check_stderr_is_only_these_errors()


@pytest.mark.parametrize("suffix", [".usda", ".usdc"])
def test_a_file_size_limit_while_usd_writes_is_one_short_line(tmp_path: Path, suffix: str) -> None:
    """usd-core's failed write used to surface as up to 1.8 MB of repeated pxr errors on one line (exit 3)."""
    import subprocess
    import sys

    from robustness_helpers import ROOT

    _usd_character(tmp_path / f"big{suffix}", n_frames=300, joints=30)
    code = (
        "import resource, sys; resource.setrlimit(resource.RLIMIT_FSIZE, (40000, 40000));"
        "from kfusd.cli import main; sys.exit(main(sys.argv[1:]))"
    )
    before = tree(tmp_path)
    proc = subprocess.run(
        [sys.executable, "-c", code, "compress", f"big{suffix}", "--max-error", "0.01mm"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=300,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
    )
    assert proc.returncode in (2, 3), proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and len(lines[0]) < 400, proc.stderr[:2000]
    assert "USD could not write" in lines[0] and "File too large" in lines[0], lines[0]
    assert tree(tmp_path) == before
