"""Issue 18.4: a USD output keeps its value types (quatf[], float3[], half3[]) and its report shows the time-sample
bytes per kind of data, like glTF's ``by_kind``."""

from __future__ import annotations

from pathlib import Path

from builders.usd import character
from pxr import Usd, UsdSkel

from kfusd.api import compress

TYPES = {"rotations": ("quatf[]", 16), "translations": ("float3[]", 12), "scales": ("half3[]", 6)}
KIND = {"rotations": "rotation", "translations": "translation", "scales": "scale"}


def _attributes(path: Path) -> dict[str, tuple[str, int, int]]:
    """name -> (value type, time samples, elements) of the file's SkelAnimation."""
    stage = Usd.Stage.Open(str(path))
    anim = next(UsdSkel.Animation(p) for p in stage.Traverse() if p.IsA(UsdSkel.Animation))
    out = {}
    for name in TYPES:
        attr = anim.GetPrim().GetAttribute(name)
        times = attr.GetTimeSamples()
        out[name] = (str(attr.GetTypeName()), len(times), len(attr.Get(times[0])) if times else 0)
    return out


def test_usd_keeps_value_types_and_reports_bytes_per_kind(tmp_path: Path) -> None:
    src = character(tmp_path / "char.usda", n_times=41)
    dest = tmp_path / "char.kf.usda"
    report = compress(src, dest, report=False, max_error="1mm", bound="joints").data
    for side, path in (("input", src), ("output", dest)):
        attrs = _attributes(path)
        block = report[side]["animation_bytes"]
        by_kind = block["by_kind"]
        for name, (vtype, times, elements) in attrs.items():
            assert vtype == TYPES[name][0], f"{side} {name} is {vtype}"
            assert by_kind[KIND[name]] == times * elements * TYPES[name][1], (side, name, by_kind)
        assert by_kind["times"] == 8 * sum(t for _, t, _ in attrs.values())
        assert sum(by_kind.values()) == block["bytes"]
    assert report["output"]["animation_bytes"]["bytes"] < report["input"]["animation_bytes"]["bytes"]
