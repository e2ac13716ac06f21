"""BVH reader: structure, Euler conventions, forward kinematics against an independent computation, bad files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from builders.bvh import SMALL

from kfusd.errors import InputError
from kfusd.io.bvh import CMU_METERS_PER_UNIT, read_bvh
from kfusd.kinematics import clip_world_positions
from kfusd.model import Kind


def _rot(axis: str, deg: float) -> np.ndarray:
    """Hand-written rotation matrix about a principal axis (column vectors), independent of kfusd.quat."""
    c, s = np.cos(np.radians(deg)), np.sin(np.radians(deg))
    if axis == "X":
        return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    if axis == "Y":
        return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def _reference_fk(text: str) -> tuple[list[str], np.ndarray]:
    """An independent BVH forward kinematics: 4x4 matrices, channels applied in file order."""
    lines = [ln.split() for ln in text.splitlines() if ln.strip()]
    names, parents, offsets, chans = [], [], [], []
    stack: list[int] = []
    i = 1
    while lines[i][0] != "MOTION":
        tok = lines[i]
        if tok[0] in ("ROOT", "JOINT") or tok[0] == "End":
            name = tok[1] if tok[0] != "End" else names[stack[-1]] + "_End"
            names.append(name)
            parents.append(stack[-1] if stack else -1)
            offsets.append([float(v) for v in lines[i + 2][1:4]])
            if tok[0] != "End":
                chans.append(lines[i + 3][2:])
                i += 4
            else:
                chans.append([])
                i += 3
            stack.append(len(names) - 1)
        elif tok[0] == "}":
            stack.pop()
            i += 1
    frames = [[float(v) for v in ln] for ln in lines[i + 3 :]]
    out = np.zeros((len(frames), len(names), 3))
    for f, vals in enumerate(frames):
        k = 0
        world = []
        for j in range(len(names)):
            m = np.eye(4)
            m[:3, 3] = offsets[j]
            for c in chans[j]:
                v = vals[k]
                k += 1
                step = np.eye(4)
                if c.endswith("position"):
                    step[:3, 3] = {"X": [v, 0, 0], "Y": [0, v, 0], "Z": [0, 0, v]}[c[0]]
                else:
                    step[:3, :3] = _rot(c[0], v)
                m = m @ step
            world.append(m if parents[j] < 0 else world[parents[j]] @ m)
            out[f, j] = world[-1][:3, 3]
    return names, out


def _write(tmp_path: Path, text: str, name: str = "clip.bvh") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def test_structure_and_conventions(tmp_path: Path) -> None:
    anim = read_bvh(_write(tmp_path, SMALL), units=1.0)
    clip = anim.clips[0]
    assert clip.skeleton.names == ["Hips", "Spine", "Head", "Head_End", "Leg"]
    assert list(clip.skeleton.parents) == [-1, 0, 1, 2, 0]
    assert clip.frame_rate == pytest.approx(30.0, abs=1e-3)
    np.testing.assert_allclose(clip.tracks[0].times, [0, 0.0333333, 0.0666666])
    orders = {t.id: t.euler_order for t in clip.tracks if t.kind == Kind.ROTATION}
    assert orders == {"Hips/rotation": "ZXY", "Spine/rotation": "ZYX", "Head/rotation": "XYZ", "Leg/rotation": "YZX"}
    assert {t.id for t in clip.tracks if t.kind == Kind.TRANSLATION} == {"Hips/translation"}


def test_forward_kinematics_matches_independent_computation(tmp_path: Path) -> None:
    clip = read_bvh(_write(tmp_path, SMALL), units=1.0).clips[0]
    names, ref = _reference_fk(SMALL)
    got = clip_world_positions(clip, clip.tracks[0].times)
    assert names == clip.skeleton.names
    np.testing.assert_allclose(got, ref, atol=1e-9)


def test_corpus_fk_matches_independent_computation(corpus: Path, tmp_path: Path) -> None:
    path = corpus / "bvh" / "cmu_131_01.bvh"
    text = path.read_text()
    head, motion = text.split("MOTION")
    rows = [ln for ln in motion.splitlines() if ln.strip()][2:]
    picked = "\n".join(rows[i] for i in (0, 250, 500, 993))
    short = f"{head}MOTION\nFrames: 4\nFrame Time: .0083333\n{picked}\n"
    clip = read_bvh(_write(tmp_path, short), units=1.0).clips[0]
    names, ref = _reference_fk(short)
    got = clip_world_positions(clip, clip.tracks[0].times)
    np.testing.assert_allclose(got, ref, atol=1e-9)


@pytest.mark.parametrize(
    ("name", "joints", "frames"),
    [("cmu_01_01.bvh", 38, 2752), ("cmu_131_01.bvh", 38, 994), ("cmu_60_12_scaled.bvh", 57, 1690)],
)
def test_corpus_clips(corpus: Path, name: str, joints: int, frames: int) -> None:
    anim = read_bvh(corpus / "bvh" / name)
    clip = anim.clips[0]
    assert len(clip.skeleton) == joints
    assert all(t.keys == frames for t in clip.tracks)
    assert clip.frame_rate == 120.0
    want = CMU_METERS_PER_UNIT if name.startswith("cmu_0") or name.startswith("cmu_131") else 1.0
    assert clip.skeleton.meters_per_unit == pytest.approx(want)
    assert any("units guessed" in n for n in anim.notes)


BAD = [
    ("empty", "", "unexpected end of file", None),
    ("not bvh", "HELLO\n", "expected HIERARCHY", 1),
    ("truncated", SMALL.rsplit("\n", 2)[0] + "\n", "truncated", 30),
    ("value count", SMALL.replace("0 0 0 45 -30 60", "0 0 45 -30 60"), "needs 15 numbers, found 14", 30),
    ("non numeric", SMALL.replace("-120 33 7", "-120 abc 7"), "non-numeric", 31),
    ("nan", SMALL.replace("-120 33 7", "-120 nan 7"), "NaN", 31),
    ("unbalanced", SMALL.replace("MOTION", "}\nMOTION"), "unbalanced", 26),
    ("unclosed", SMALL.replace("\t}\n}\nMOTION", "\t}\nMOTION"), "before joint 'Hips' is closed", 25),
    ("bad channel", SMALL.replace("Zrotation Yrotation Xrotation", "Zrotation Qrotation Xrotation"), "unknown", 9),
    ("channel count", SMALL.replace("CHANNELS 3 Zrotation Y", "CHANNELS 4 Zrotation Y"), "says 4 but lists 3", 9),
    ("bad offset", SMALL.replace("OFFSET 1.0 5.0 0.5", "OFFSET 1.0 5.0"), "OFFSET needs 3", 12),
    ("no frames", SMALL.replace("Frames: 3", "Frames: 0"), "no frames", 27),
    ("frame time", SMALL.replace("0.0333333", "-1"), "positive", 28),
    ("extra lines", SMALL + "1 2 3 4 5 6 7 8 9 10 11 12 13 14 15\n", "more than Frames", 32),
]


@pytest.mark.parametrize(("case", "text", "message", "line"), BAD, ids=[b[0] for b in BAD])
def test_bad_files_get_one_line_errors(tmp_path: Path, case: str, text: str, message: str, line: int | None) -> None:
    path = _write(tmp_path, text)
    before = path.read_bytes()
    with pytest.raises(InputError) as exc:
        read_bvh(path)
    err = exc.value
    assert message in err.problem
    assert err.line == line
    assert str(path) in str(err) and "\n" not in str(err)
    assert path.read_bytes() == before
