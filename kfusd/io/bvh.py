"""BVH motion capture reader: HIERARCHY and MOTION sections into one :class:`~kfusd.model.Clip`.

What BVH defines, and how it maps to the model:

- Each ``ROOT``/``JOINT`` becomes a joint; each ``End Site`` becomes a joint named ``<parent>_End`` with no
  tracks (it gives a leaf rotation a lever arm in the error metric, and converted rigs a bone tip).
- A joint's local transform is ``T(OFFSET + position channels) * R``, where R multiplies the rotation channels
  in the order the file lists them, left to right, as intrinsic rotations about the parent-aligned axes:
  ``CHANNELS 3 Zrotation Xrotation Yrotation`` means ``R = Rz(z) @ Rx(x) @ Ry(y)`` (column vectors), the
  convention of the Biovision format and of the CMU conversions. Angles are degrees in the file.
- Rotation tracks carry ``euler_order`` (e.g. "ZXY") so the paper method can draw the file's own motion graphs.
- Sample times are ``frame * Frame Time`` seconds. Each track is its own key-sharing group: BVH itself is only
  read; a writer regroups tracks by its own format's rules.
- Units: BVH does not say. ``units="auto"`` (the default) guesses from the rest-pose height of the skeleton
  (documented in :func:`guess_meters_per_unit`); pass a number (metres per unit) to override.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from kfusd import limits, quat
from kfusd.errors import InputError, UsageError
from kfusd.model import Animations, Clip, Interpolation, Joint, Kind, Skeleton, Track

CMU_METERS_PER_UNIT = 0.0254 / 0.45
"""The CMU/cgspeed BVH unit: the ASF ``length 0.45`` unit, 1/0.45 inch = 0.05644 m."""


MIN_FRAME_TIME = 1e-6
MAX_FRAME_TIME = 1e6
"""``Frame Time`` values kfusd accepts (seconds): 1 microsecond .. 1e6 s. Outside it the frame rate (1 / Frame
Time) or the sample times overflow or lose all precision (1e-320 gives an infinite rate, 1e308 infinite times)."""

MAX_COORDINATE = 1e15
"""Largest magnitude of a BVH position kfusd accepts (OFFSET, OFFSET + position channel, rest-pose world
position), in file units: beyond it float64 sums lose all sub-unit precision and squares overflow."""

_AXIS_CHANNELS = {"Xrotation": "X", "Yrotation": "Y", "Zrotation": "Z"}
_POS_CHANNELS = {"Xposition": 0, "Yposition": 1, "Zposition": 2}


@dataclass
class _Node:
    name: str
    parent: int
    offset: np.ndarray
    channels: list[str] = field(default_factory=list)
    first_channel: int = 0
    end_site: bool = False


class _Lines:
    """Token reader that remembers line numbers for error messages."""

    def __init__(self, path: Path, lines: list[str]) -> None:
        self.path = path
        self.lines = lines
        self.i = 0

    def next(self, what: str) -> tuple[list[str], int]:
        while self.i < len(self.lines):
            line = self.lines[self.i]
            self.i += 1
            toks = line.split()
            if toks:
                return toks, self.i
        raise InputError(self.path, f"unexpected end of file while reading {what}", line=len(self.lines) or None)


def _floats(path: Path, toks: list[str], n: int, lineno: int, what: str) -> np.ndarray:
    if len(toks) != n:
        raise InputError(path, f"{what} needs {n} numbers, found {len(toks)}", line=lineno)
    try:
        vals = [float(t) for t in toks]
    except ValueError:
        raise InputError(path, f"{what} has a non-numeric value", line=lineno) from None
    if not all(math.isfinite(v) for v in vals):  # plain Python: called once per joint, numpy costs 10x more here
        raise InputError(path, f"{what} has a NaN or infinite value", line=lineno)
    return np.array(vals)


def _parse_hierarchy(src: _Lines) -> tuple[list[_Node], int]:
    path = src.path
    toks, ln = src.next("HIERARCHY")
    if toks != ["HIERARCHY"]:
        raise InputError(path, "not a BVH file: expected HIERARCHY", line=ln)
    nodes: list[_Node] = []
    stack: list[int] = []
    nchan = 0
    toks, ln = src.next("ROOT")
    while True:
        head = toks[0]
        if head in ("ROOT", "JOINT"):
            if head == "ROOT" and stack:
                raise InputError(path, "ROOT inside another joint", line=ln)
            if head == "JOINT" and not stack:
                raise InputError(path, "JOINT outside any ROOT", line=ln)
            if len(toks) < 2:
                raise InputError(path, f"{head} without a name", line=ln)
            name = " ".join(toks[1:])
            parent = stack[-1] if stack else -1
            node = _Node(name, parent, np.zeros(3))
        elif head == "End" and len(toks) >= 2 and toks[1] == "Site":
            if not stack:
                raise InputError(path, "End Site outside any joint", line=ln)
            node = _Node(f"{nodes[stack[-1]].name}_End", stack[-1], np.zeros(3), end_site=True)
        elif head == "MOTION":
            if stack:
                raise InputError(path, f"MOTION before joint {nodes[stack[-1]].name!r} is closed", line=ln)
            break
        elif head == "}":
            if not stack:
                raise InputError(path, "unbalanced '}'", line=ln)
            stack.pop()
            toks, ln = src.next("HIERARCHY")
            continue
        else:
            raise InputError(path, f"unexpected {head!r} in HIERARCHY", line=ln)
        toks, ln = src.next("'{'")
        if toks != ["{"]:
            raise InputError(path, f"expected '{{' after {head} {node.name!r}", line=ln)
        toks, ln = src.next("OFFSET")
        if toks[0] != "OFFSET":
            raise InputError(path, f"expected OFFSET in {node.name!r}", line=ln)
        node.offset = _floats(path, toks[1:], 3, ln, "OFFSET")
        if max(abs(float(v)) for v in node.offset) > MAX_COORDINATE:
            raise InputError(path, f"OFFSET of {node.name!r} is larger than {MAX_COORDINATE:g} units", line=ln)
        if not node.end_site:
            toks, ln = src.next("CHANNELS")
            if toks[0] != "CHANNELS":
                raise InputError(path, f"expected CHANNELS in {node.name!r}", line=ln)
            try:
                count = int(toks[1])
            except (IndexError, ValueError):
                raise InputError(path, "CHANNELS needs a count", line=ln) from None
            names = toks[2:]
            if count != len(names):
                raise InputError(path, f"CHANNELS says {count} but lists {len(names)}", line=ln)
            for c in names:
                if c not in _AXIS_CHANNELS and c not in _POS_CHANNELS:
                    raise InputError(path, f"unknown channel {c!r}", line=ln)
            if len(set(names)) != len(names):
                raise InputError(path, "a channel is listed twice", line=ln)
            node.channels = names
            node.first_channel = nchan
            nchan += count
        nodes.append(node)
        stack.append(len(nodes) - 1)
        toks, ln = src.next("HIERARCHY")
    if not nodes:
        raise InputError(path, "HIERARCHY has no joints", line=ln)
    return nodes, nchan


def _parse_motion(src: _Lines, nchan: int) -> tuple[np.ndarray, float]:
    path = src.path
    toks, ln = src.next("Frames")
    if len(toks) != 2 or toks[0] != "Frames:":
        raise InputError(path, "expected 'Frames: N'", line=ln)
    try:
        frames = int(toks[1])
    except ValueError:
        raise InputError(path, "Frames is not a whole number", line=ln) from None
    if frames < 1:
        raise InputError(path, "the clip has no frames", line=ln)
    toks, ln = src.next("Frame Time")
    if len(toks) != 3 or toks[:2] != ["Frame", "Time:"]:
        raise InputError(path, "expected 'Frame Time: seconds'", line=ln)
    try:
        dt = float(toks[2])
    except ValueError:
        raise InputError(path, "Frame Time is not a number", line=ln) from None
    if not (np.isfinite(dt) and dt > 0):
        raise InputError(path, "Frame Time must be a positive number of seconds", line=ln)
    if not MIN_FRAME_TIME <= dt <= MAX_FRAME_TIME:
        raise InputError(
            path, f"Frame Time {toks[2]} s is outside {MIN_FRAME_TIME:g}..{MAX_FRAME_TIME:g} seconds", line=ln
        )
    start = src.i
    body = [(i + 1, line) for i, line in enumerate(src.lines[start:], start) if line.strip()]
    if len(body) < frames:
        last = body[-1][0] if body else len(src.lines)
        raise InputError(path, f"file is truncated: Frames says {frames} but {len(body)} motion lines follow", last)
    if len(body) > frames:
        raise InputError(path, f"{len(body) - frames} motion lines more than Frames: {frames}", line=body[frames][0])
    text = " ".join(line for _, line in body)
    try:
        data = np.array(text.split(), dtype=np.float64)
    except ValueError:
        data = None
    if data is None or data.size != frames * nchan or not np.all(np.isfinite(data)):
        for lineno, line in body:  # find the first bad line for the message
            _floats(path, line.split(), nchan, lineno, "motion line")
        raise InputError(path, "motion data does not match the channels", line=body[0][0])
    return data.reshape(frames, nchan), dt


def guess_meters_per_unit(height: float) -> float:
    """Metres per BVH unit guessed from the rest-pose height (scene units, top joint minus bottom joint).

    A standing human is 1-2 m tall from feet to head: a height in 0.5-3 means metres; in 10-50, the CMU
    unit (1/0.45 inch; CMU skeletons are about 30 units); in 50-300, centimetres; in 300-3000, millimetres;
    otherwise metres (and the report says units were guessed).
    """
    if 0.5 <= height <= 3.0:
        return 1.0
    if 10.0 <= height < 50.0:
        return CMU_METERS_PER_UNIT
    if 50.0 <= height <= 300.0:
        return 0.01
    if 300.0 < height <= 3000.0:
        return 0.001
    return 1.0


def rest_height(world: np.ndarray) -> tuple[float, int]:
    """The rest pose's height (scene units) and the axis it lies along (1: Y). BVH does not say which axis is
    up; most files are Y-up, but Z-up exports exist (a standing human whose Y extent is its depth): where
    another axis's extent is more than twice the Y extent, that axis is taken as up. A Y-up figure in a T-pose
    (arm span about its height) keeps Y."""
    extent = world.max(axis=0) - world.min(axis=0)
    axis = int(np.argmax(extent))
    if not extent[axis] > 2.0 * extent[1]:
        axis = 1
    return float(extent[axis]), axis


def read_bvh(path: str | Path, *, units: float | str = "auto") -> Animations:
    """Read a BVH file into one clip.

    ``units``: metres per BVH unit, or "auto" (see :func:`guess_meters_per_unit`). Raises InputError, with the
    line number, on a malformed file (bad hierarchy, wrong value count on a motion line, a non-numeric value,
    a truncated file), and before reading a file over :func:`kfusd.limits.max_input_bytes` or one whose
    parsing would need more memory than :func:`kfusd.limits.memory_budget` (see docs/robustness.md).
    """
    path = Path(path)
    size = limits.check_file_size(path)
    limits.check_memory(path, size * limits.BVH_MEMORY_PER_BYTE, f"reading this {limits.format_bytes(size)} BVH")
    raw = limits.read_regular_file(path)
    try:
        text = raw.decode("utf-8-sig")  # a UTF-8 byte-order mark (Windows editors write one) is not content
    except UnicodeDecodeError:
        text = raw.decode("latin-1")
    if "\x00" in text:
        raise InputError(path, "not a text BVH file (contains NUL bytes)")
    src = _Lines(path, text.splitlines())
    nodes, nchan = _parse_hierarchy(src)
    seen: set[str] = set()
    for node in nodes:  # linear, and before the motion: a 60k-joint file with its duplicate at the end took 90 s
        if node.name in seen:
            raise InputError(path, f"joint name {node.name!r} is used twice")
        seen.add(node.name)
    if nchan == 0:
        raise InputError(path, "HIERARCHY declares no channels")
    _check_joint_paths(path, nodes, size)
    data, dt = _parse_motion(src, nchan)
    frames = data.shape[0]
    times = np.arange(frames, dtype=np.float64) * dt

    joints = [Joint(n.name, n.parent, translation=n.offset.copy()) for n in nodes]
    notes: list[str] = []
    tracks: list[Track] = []
    for j, node in enumerate(nodes):
        cols = {c: node.first_channel + k for k, c in enumerate(node.channels)}
        rot = [c for c in node.channels if c in _AXIS_CHANNELS]
        pos = [c for c in node.channels if c in _POS_CHANNELS]
        if pos:
            t = np.broadcast_to(node.offset, (frames, 3)).copy()
            with np.errstate(over="ignore"):
                for c in pos:
                    t[:, _POS_CHANNELS[c]] += data[:, cols[c]]
            far = np.abs(t).max(axis=1) > MAX_COORDINATE
            if far.any():
                raise InputError(
                    path,
                    f"joint {node.name!r}: OFFSET plus position is larger than {MAX_COORDINATE:g} units "
                    f"(frame {int(np.argmax(far))})",
                )
            tracks.append(Track(f"{node.name}/translation", j, Kind.TRANSLATION, times, t, Interpolation.LINEAR))
        if rot:
            order = "".join(_AXIS_CHANNELS[c] for c in rot)
            angles = np.radians(data[:, [cols[c] for c in rot]])
            if len(rot) < 3:  # pad to three axes with zero angles about the unused ones
                missing = [a for a in "XYZ" if a not in order]
                order += "".join(missing[: 3 - len(rot)])
                angles = np.concatenate([angles, np.zeros((frames, 3 - len(rot)))], axis=1)
            q = quat.make_continuous(quat.from_euler(angles, order))
            tracks.append(
                Track(f"{node.name}/rotation", j, Kind.ROTATION, times, q, Interpolation.LINEAR, euler_order=order)
            )

    skeleton = Skeleton(joints)
    world = _rest_world_positions(skeleton)
    if not np.abs(world).max() <= MAX_COORDINATE:
        raise InputError(path, f"the rest pose reaches farther than {MAX_COORDINATE:g} units from the root")
    if units == "auto":
        height, axis = rest_height(world)
        mpu = guess_meters_per_unit(height)
        along = "" if axis == 1 else f" (along {'XYZ'[axis]}: the skeleton is not Y-up)"
        notes.append(
            f"BVH units guessed from rest height {height:.3g}{along}: {mpu:.6g} m per unit (override with --units)"
        )
    else:
        mpu = float(units)
        if not (np.isfinite(mpu) and mpu > 0):
            raise InputError(path, f"units must be a positive number of metres per unit, got {units!r}")
    skeleton.meters_per_unit = mpu
    rate = 1.0 / dt
    if abs(rate - round(rate)) < 0.01:  # "Frame Time: .0083333" means 120 fps
        rate = float(round(rate))
    clip = Clip(path.stem, skeleton, tracks, frame_rate=rate)
    return Animations([clip], str(path), "bvh", notes)


def _rest_world_positions(skeleton: Skeleton) -> np.ndarray:
    pos = np.zeros((len(skeleton), 3))
    for i, j in enumerate(skeleton.joints):
        pos[i] = j.translation + (pos[j.parent] if j.parent >= 0 else 0.0)
    return pos


def _check_joint_paths(path: Path, nodes: list, size: int) -> None:
    """:func:`kfusd.limits.check_joint_paths` for the BVH hierarchy ``nodes``, before the motion is parsed."""
    limits.check_joint_paths(
        path, [len(n.name) for n in nodes], [n.parent for n in nodes], size, "the joints' full paths of this BVH"
    )


class BvhDocument:
    """An opened BVH file. BVH is read only: kfusd writes its reduction as USD or glTF (see kfusd.convert)."""

    def __init__(self, path: Path, animations: Animations) -> None:
        self.path = path
        self.animations = animations

    @classmethod
    def open(cls, path: str | Path, *, units: float | str = "auto") -> BvhDocument:
        return cls(Path(path), read_bvh(path, units=units))

    def save(self, clips: list[Clip], dest: Path) -> list[Path]:
        """Never: kfusd does not write BVH. A BVH input is written as USD or glTF by
        :func:`kfusd.convert.save_as`, which the compress flow calls when the output's format differs from the
        input's. Raises UsageError (bad usage, one line, naming the formats kfusd writes)."""
        raise UsageError(Path(dest), "kfusd does not write BVH: name a .usda, .usdc, .usd, .usdz, .glb or .gltf output")

    def default_output(self) -> Path:
        """Where ``kfusd compress clip.bvh`` writes without ``-o``: see :func:`default_output`."""
        return default_output(self.path)


def default_output(path: Path) -> Path:
    """Where ``kfusd compress clip.bvh`` writes without ``-o``: ``clip.kf.usda`` beside the input (USD, the
    project's first format), or ``clip.bvh.kf.usda`` when a ``clip.usda`` beside it would write ``clip.kf.usda``
    itself (so the two inputs never replace each other's output or report). Known before the file is read."""
    path = Path(path)
    stem = path.name if path.with_name(f"{path.stem}.usda").is_file() else path.stem
    return path.with_name(f"{stem}.kf.usda")
