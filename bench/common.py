"""Shared machinery of the peer benchmarks: run a CLI and time it, read any tool's glTF output, count its
animation keys and bytes, and measure it against the original with kfusd's world-space metric.

Nothing here trusts a tool's own report. Every file, the original included, is decoded by
:class:`kfusd.io.gltf.GltfDocument` and played with :mod:`kfusd.interpolate` + :mod:`kfusd.kinematics` in its own
node hierarchy, with its own rest values for channels it does not animate. Nodes of an output are matched to the
original's by name (by a path of sibling positions where names are missing or repeated), so tools may reorder,
rename-free, add or drop nodes and channels and resample times.
"""

from __future__ import annotations

import json
import os
import shutil
import struct
import subprocess
import sys
import tempfile
import time
import urllib.parse
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from kfusd import quat  # noqa: E402
from kfusd.interpolate import evaluate  # noqa: E402
from kfusd.io.gltf import GltfDocument  # noqa: E402
from kfusd.io.gltf_accessors import animation_bytes  # noqa: E402,F401  (one definition; peers.py imports it from here)
from kfusd.kinematics import local_pose, world_transforms  # noqa: E402
from kfusd.model import Clip, Kind  # noqa: E402
from kfusd.options import DEFAULT_VIRTUAL_DISTANCE_M  # noqa: E402

NODE_BIN = ROOT / "tools" / "node_modules" / ".bin"
GLTF_TRANSFORM = NODE_BIN / "gltf-transform"
GLTFPACK = NODE_BIN / "gltfpack"
CORPUS = Path(os.environ.get("KFUSD_CORPUS", ROOT.parent / "shared" / "corpus"))
_CHUNK = 4096


# ------------------------------------------------------------------------------------------------ processes


@dataclass
class Run:
    """One finished process: wall seconds, peak resident memory (MiB) of it and its waited-for children."""

    argv: list[str]
    seconds: float
    peak_mib: float
    returncode: int
    stdout: str
    stderr: str
    cpu_seconds: float = float("nan")
    """User + system CPU seconds of the process (GNU time), NaN when unknown."""

    @property
    def ok(self) -> bool:
        return self.returncode == 0

    def failure(self) -> str:
        lines = [line for line in (self.stderr + self.stdout).splitlines() if line.strip()]
        return f"exit {self.returncode}: {lines[-1] if lines else '(no output)'}"


TIME = shutil.which("time", path="/usr/bin:/bin")
"""GNU time, for the peak RSS of the tool alone (``wait4`` on a child forked from this Python process would
report this process's own size: Linux keeps the pre-exec high-water mark)."""


def run(argv: list[str | Path], *, env: dict[str, str] | None = None) -> Run:
    """Run ``argv`` to completion. Wall time from spawn to exit; peak RSS and CPU time from GNU time when
    present (NaN else)."""
    args = [str(a) for a in argv]
    with tempfile.TemporaryDirectory(prefix="kfusd-run-") as folder:
        rss_file = Path(folder) / "rss"
        cmd = [TIME, "-q", "-f", "%M %U %S", "-o", str(rss_file), *args] if TIME else args
        start = time.perf_counter()
        proc = subprocess.run(cmd, capture_output=True, env=env)
        seconds = time.perf_counter() - start
        try:
            rss_kib, user, system = rss_file.read_text().split()[-3:]
            peak, cpu = float(rss_kib) / 1024.0, float(user) + float(system)
        except (OSError, ValueError):
            peak = cpu = float("nan")
        return Run(
            args,
            seconds,
            peak,
            proc.returncode,
            proc.stdout.decode("utf-8", "replace"),
            proc.stderr.decode("utf-8", "replace"),
            cpu,
        )


def kfusd_report_seconds(dest: Path) -> float | None:
    """kfusd's own in-process wall seconds (read, reduce, verify, write; no interpreter start-up) from the report
    it wrote beside ``dest``."""
    try:
        return float(json.loads(dest.with_name(dest.stem + ".report.json").read_text())["wall_seconds"])
    except (OSError, KeyError, TypeError, ValueError):
        return None


def kfusd_env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    return env


def kfusd_compress(src: Path, dest: Path, max_error_m: float, max_weight_error: float | None = None) -> Run:
    """``python -m kfusd compress src -o dest --max-error <m>m`` (no config file, report beside dest).

    The tolerance is passed as ``repr`` of the float, so kfusd gets exactly the value measured elsewhere."""
    argv: list[str | Path] = [sys.executable, "-m", "kfusd", "compress", src, "-o", dest, "--no-config", "-q"]
    argv += ["--max-error", f"{max_error_m!r}m"]
    if max_weight_error is not None:
        argv += ["--max-weight-error", repr(max_weight_error)]
    return run(argv, env=kfusd_env())


def gltf_transform_resample(src: Path, dest: Path) -> Run:
    """``gltf-transform resample src dest`` at its default tolerance (1e-4 per component)."""
    return run([GLTF_TRANSFORM, "resample", src, dest])


def gltfpack(src: Path, dest: Path, *extra: str) -> Run:
    """``gltfpack -i src -o dest [extra]`` (no -c: no meshopt compression)."""
    return run([GLTFPACK, "-i", src, "-o", dest, *extra])


def node_tools_present() -> bool:
    return GLTF_TRANSFORM.exists() and GLTFPACK.exists() and shutil.which("node") is not None


def reducer_present() -> bool:
    return (ROOT / "kfusd" / "reduce" / "__init__.py").exists()


# ------------------------------------------------------------------------------------------------ containers


def read_container(path: Path) -> tuple[dict, list[bytes]]:
    """The glTF JSON and its buffers' bytes (GLB BIN chunk, external files, data: URIs)."""
    data = path.read_bytes()
    if data[:4] == b"glTF":
        json_len = struct.unpack_from("<I", data, 12)[0]
        doc = json.loads(data[20 : 20 + json_len])
        rest = 20 + json_len
        blob = b""
        if rest + 8 <= len(data):
            bin_len = struct.unpack_from("<I", data, rest)[0]
            blob = data[rest + 8 : rest + 8 + bin_len]
    else:
        doc = json.loads(data)
        blob = b""
    buffers = []
    for i, buf in enumerate(doc.get("buffers") or []):
        uri = buf.get("uri")
        if uri is None:
            buffers.append(blob if i == 0 else b"")
        elif uri.startswith("data:"):
            import base64

            buffers.append(base64.b64decode(uri.split(",", 1)[1]))
        else:
            buffers.append((path.parent / urllib.parse.unquote(uri)).read_bytes())
    return doc, buffers


COMPONENT_NAMES = {5120: "BYTE", 5121: "UBYTE", 5122: "SHORT", 5123: "USHORT", 5125: "UINT", 5126: "FLOAT"}


def animation_parts(path: Path, rotation_bits: int = 16) -> dict[str, tuple[int, int, int, int]]:
    """Where a glTF file's animation bytes go, per part ``"<times|channel path> <component type>"``: (accessors,
    key count, stored bytes, zlib level 9 of the part's bytes alone), accessors used by several samplers counted
    once, meshopt-compressed views (not decoded here) skipped. ``rotation_bits`` < 16: normalized SHORT
    rotations rounded to that many bits first (a what-if for deflate, the bound NOT checked)."""
    import zlib

    from kfusd.io.gltf_accessors import AccessorError, read_accessor_raw

    doc, buffers = read_container(path)
    role: dict[int, str] = {}
    for anim in doc.get("animations") or []:
        samplers = anim.get("samplers") or []
        for s in samplers:
            role.setdefault(s["input"], "times")
        for c in anim.get("channels") or []:
            role.setdefault(samplers[c["sampler"]]["output"], (c.get("target") or {}).get("path") or "other")
    parts: dict[str, list] = {}
    for index, name in sorted(role.items()):
        acc = doc["accessors"][index]
        try:
            raw = read_accessor_raw(doc, buffers, index)
        except AccessorError:
            continue
        if name == "rotation" and raw.dtype == np.int16 and rotation_bits < 16:
            step = 1 << (16 - rotation_bits)
            raw = np.clip(np.round(raw.astype(np.float64) / step) * step, -32767, 32767).astype(np.int16)
        key = f"{name} {COMPONENT_NAMES.get(acc.get('componentType'), '?')}"
        entry = parts.setdefault(key, [0, 0, []])
        entry[0] += 1
        entry[1] += int(acc["count"])
        entry[2].append(raw.tobytes())
    out = {}
    for key, (n, count, chunks) in sorted(parts.items()):
        data = b"".join(chunks)
        out[key] = (n, count, len(data), len(zlib.compress(data, 9)))
    return out


def file_bytes(path: Path) -> int:
    """Bytes on disk: the .glb, or the .gltf plus the external buffers and images it names."""
    total = path.stat().st_size
    if path.suffix.lower() == ".gltf":
        doc = json.loads(path.read_bytes())
        for item in (doc.get("buffers") or []) + (doc.get("images") or []):
            uri = item.get("uri")
            if isinstance(uri, str) and not uri.startswith("data:"):
                total += (path.parent / urllib.parse.unquote(uri)).stat().st_size
    return total


# ------------------------------------------------------------------------------------------------ decoded files


@dataclass
class Channel:
    """One glTF animation channel as a tool wrote it."""

    node: int
    """glTF node index in its own file."""
    path: str
    """"translation", "rotation", "scale" or "weights"."""
    keys: int
    """Input accessor count of its sampler."""
    track: object
    """The decoded kfusd Track."""


@dataclass
class Animation:
    name: str
    clip: Clip
    channels: list[Channel]


@dataclass
class GltfFile:
    """A glTF file decoded by kfusd, with node identities that survive other tools' rewrites."""

    path: Path
    doc: dict
    document: GltfDocument
    animations: list[Animation]
    node_keys: list[str]
    node_parent: list[int]
    joint_of_node: dict[int, int]
    anim_bytes: int
    file_bytes: int

    @classmethod
    def load(cls, path: Path) -> GltfFile:
        doc, _ = read_container(path)
        document = GltfDocument.open(path)
        nodes = doc.get("nodes") or []
        parent = [-1] * len(nodes)
        for i, n in enumerate(nodes):
            for c in n.get("children") or []:
                parent[c] = i
        animations = []
        paths = {k: k.value for k in Kind}
        for a, clip in enumerate(document.animations.clips):
            anim = doc["animations"][a]
            channels = []
            for track in clip.tracks:
                c = int(track.id.split("/ch")[1])
                ch = anim["channels"][c]
                sampler = anim["samplers"][ch["sampler"]]
                keys = int(doc["accessors"][sampler["input"]]["count"])
                channels.append(Channel(ch["target"]["node"], paths[track.kind], keys, track))
            animations.append(Animation(clip.name, clip, channels))
        joint_of_node = {n: j for j, n in enumerate(document.joint_nodes)}
        return cls(
            path,
            doc,
            document,
            animations,
            _node_keys(doc, parent),
            parent,
            joint_of_node,
            animation_bytes(doc),
            file_bytes(path),
        )

    def animation_named(self, name: str, index: int) -> Animation | None:
        """The animation with this name (unique), else the one at ``index`` if it has the same name or none."""
        same = [a for a in self.animations if a.name == name]
        if len(same) == 1:
            return same[0]
        return self.animations[index] if index < len(self.animations) else None

    def default_weights(self, node: int) -> np.ndarray | None:
        """The weights a node's mesh shows when no channel animates them (node, then mesh, then zeros)."""
        n = self.doc["nodes"][node]
        if "mesh" not in n:
            return None
        mesh = self.doc["meshes"][n["mesh"]]
        if n.get("weights") is not None:
            return np.asarray(n["weights"], dtype=np.float64)
        if mesh.get("weights") is not None:
            return np.asarray(mesh["weights"], dtype=np.float64)
        targets = max((len(p.get("targets") or []) for p in mesh.get("primitives") or []), default=0)
        return np.zeros(targets)


def _node_keys(doc: dict, parent: list[int]) -> list[str]:
    """A name per node that another tool's rewrite keeps: the node's name where it is unique in the file,
    else ``<parent key>/<name>#<k>`` with k its rank among its siblings of the same name (roots: in scene order)."""
    nodes = doc.get("nodes") or []
    names = [n.get("name") if isinstance(n.get("name"), str) else "" for n in nodes]
    counts: dict[str, int] = {}
    for name in names:
        counts[name] = counts.get(name, 0) + 1
    scene = (doc.get("scenes") or [{}])[doc.get("scene", 0) if doc.get("scenes") else 0].get("nodes") or []
    roots = list(scene) + [i for i in range(len(nodes)) if parent[i] == -1 and i not in scene]
    keys: list[str] = [""] * len(nodes)

    def visit(siblings: list[int], prefix: str) -> None:
        seen: dict[str, int] = {}
        for i in siblings:
            name = names[i]
            if name and counts[name] == 1:
                keys[i] = name
            else:
                k = seen.get(name, 0)
                keys[i] = f"{prefix}/{name}#{k}"
            seen[name] = seen.get(name, 0) + 1
            visit(nodes[i].get("children") or [], keys[i])

    visit(roots, "")
    return keys


MOVE_TOLERANCE = 1e-5
"""A channel "moves" when some key differs from the first by more than this in some component (raw glTF values:
quaternion components, scene units, scale, weights). Below it is exporter float noise (CesiumMan's baked scale
and translation channels vary by 1e-7 to 1e-6)."""


def channel_moves(track) -> bool:
    """True when some key value differs from the first by more than MOVE_TOLERANCE (or, for CUBICSPLINE, a
    tangent does)."""
    if np.any(np.abs(track.values - track.values[:1]) > MOVE_TOLERANCE):
        return True
    if track.in_tangents is not None:
        tangents = np.concatenate([track.in_tangents, track.out_tangents])
        return bool(np.any(np.abs(tangents) > MOVE_TOLERANCE))
    return False


# ------------------------------------------------------------------------------------------------ measurement


@dataclass
class ClipFigures:
    """One animation of one output against the original's, at every original sample time."""

    name: str
    samples: int
    keys_moving: int
    """Keys of the channels that move in the original (0 for such a channel the output dropped)."""
    keys_all: int
    """Keys of every channel the output stores for this animation."""
    channels_dropped: int
    """Channels that move in the original and that the output does not have."""
    position_max_m: float
    """Worst world-space distance of any node or its 3 virtual points (kfusd's metric), metres."""
    joint_max_m: float
    """Worst world-space distance of node origins alone, metres."""
    rotation_max_deg: float
    """Worst local rotation difference of any matched node, degrees."""
    weights_max: float | None
    """Worst morph weight difference, or None when the animation has no weights channel."""


@dataclass
class FileFigures:
    clips: list[ClipFigures]
    anim_bytes: int
    file_bytes: int
    unmatched_nodes: int
    """Moving original nodes the output has no node for (left out of the error)."""
    rest_mismatches: int
    """Compared nodes whose rest TRS differ from the original's by more than 1e-6 (rotation up to sign)."""
    notes: list[str] = field(default_factory=list)

    @property
    def keys_moving(self) -> int:
        return sum(c.keys_moving for c in self.clips)

    @property
    def keys_all(self) -> int:
        return sum(c.keys_all for c in self.clips)

    @property
    def position_max_m(self) -> float:
        return max((c.position_max_m for c in self.clips), default=0.0)

    @property
    def joint_max_m(self) -> float:
        return max((c.joint_max_m for c in self.clips), default=0.0)

    @property
    def rotation_max_deg(self) -> float:
        return max((c.rotation_max_deg for c in self.clips), default=0.0)

    @property
    def weights_max(self) -> float | None:
        w = [c.weights_max for c in self.clips if c.weights_max is not None]
        return max(w) if w else None

    @property
    def dropped(self) -> int:
        return sum(c.channels_dropped for c in self.clips)


def moving_targets(original: GltfFile) -> dict[int, set[tuple[int, str]]]:
    """Per original animation index: the (node, path) of channels that move."""
    return {
        a: {(ch.node, ch.path) for ch in anim.channels if channel_moves(ch.track)}
        for a, anim in enumerate(original.animations)
    }


def _mesh_owner_map(original: GltfFile, output: GltfFile, node_map: dict[int, int]) -> dict[int, int]:
    """Output node -> original node for weights: the matched node itself, or (gltfpack moves meshes into a new
    child) an unmatched mesh node whose parent matches an original node that has the mesh."""
    out = {o: n for n, o in node_map.items()}
    matched = set(out)
    for o, node in enumerate(output.doc.get("nodes") or []):
        if o in matched or "mesh" not in node:
            continue
        p = output.node_parent[o]
        if p in out and "mesh" in original.doc["nodes"][out[p]]:
            out[o] = out[p]
    return out


def _same_rest(a: tuple[np.ndarray, ...], j: int, b: tuple[np.ndarray, ...], k: int) -> bool:
    """Rest TRS of joint j of one skeleton and k of another agree to 1e-6 (rotation up to sign)."""
    (t0, r0, s0), (t1, r1, s1) = a, b
    rot = min(np.max(np.abs(r0[j] - r1[k])), np.max(np.abs(r0[j] + r1[k])))
    return bool(np.allclose(t0[j], t1[k], atol=1e-6) and rot <= 1e-6 and np.allclose(s0[j], s1[k], atol=1e-6))


def _moved_joints(clip: Clip, extra: set[int]) -> np.ndarray:
    """Boolean (J,): joints that a TRS track of ``clip`` (or a joint in ``extra``) or an ancestor animates."""
    parents = clip.skeleton.parents
    moved = np.zeros(len(parents), dtype=bool)
    for t in clip.tracks:
        if t.kind != Kind.WEIGHTS and t.joint >= 0:
            moved[t.joint] = True
    for j in extra:
        moved[j] = True
    for j, p in enumerate(parents):
        moved[j] |= p >= 0 and moved[p]
    return moved


def compare(
    original: GltfFile, output: GltfFile, virtual_distance_m: float = DEFAULT_VIRTUAL_DISTANCE_M
) -> FileFigures:
    """Keys, bytes and errors of ``output`` against ``original`` (see the module docstring).

    Errors are measured on the original nodes that the animation moves (a node animated by the original's or the
    output's animation, or below one). Static nodes are left out: kfusd and gltf-transform never change them,
    and gltfpack moves meshes into new child nodes and bakes its vertex dequantization into static mesh nodes'
    transforms, which changes no rendered pixel but would read as a node "error"."""
    by_key = {k: i for i, k in enumerate(output.node_keys)}
    node_map = {n: by_key[k] for n, k in enumerate(original.node_keys) if k in by_key}
    inverse = {o: n for n, o in node_map.items()}
    owner = _mesh_owner_map(original, output, node_map)
    moving = moving_targets(original)
    pairs = sorted((original.joint_of_node[n], output.joint_of_node[o]) for n, o in node_map.items())
    matched_joint = {j: k for j, k in pairs}
    out_skeleton = output.document.animations.clips[0].skeleton if output.animations else None
    clips: list[ClipFigures] = []
    notes: list[str] = []
    compared: set[int] = set()
    unmatched: set[int] = set()
    for a, anim in enumerate(original.animations):
        peer = output.animation_named(anim.name, a)
        if peer is None:
            notes.append(f"animation {anim.name!r} missing from the output")
        if peer is None and out_skeleton is None:
            notes.append("the output has no animation at all: errors not measured")
            clips.append(ClipFigures(anim.name, 0, 0, 0, len(moving[a]), np.nan, np.nan, np.nan, None))
            continue
        peer_clip = peer.clip if peer is not None else Clip(anim.name, out_skeleton, [])
        peer_channels = peer.channels if peer is not None else []
        peer_moves = {
            original.joint_of_node[inverse[ch.node]]
            for ch in peer_channels
            if ch.path != "weights" and ch.node in inverse
        }
        moved = _moved_joints(anim.clip, peer_moves)
        unmatched |= {j for j in np.flatnonzero(moved) if j not in matched_joint}
        use = [(j, k) for j, k in pairs if moved[j]]
        compared |= {j for j, _ in use}
        oj = np.array([p[0] for p in use], dtype=np.int64)
        pj = np.array([p[1] for p in use], dtype=np.int64)
        times = anim.clip.sample_times()
        pos = joint = rot = 0.0
        for s in range(0, len(times) if len(use) else 0, _CHUNK):
            t = times[s : s + _CHUNK]
            T0, R0, S0 = local_pose(anim.clip, t)
            WL0, WT0 = world_transforms(anim.clip.skeleton.parents, T0, R0, S0)
            T1, R1, S1 = local_pose(peer_clip, t)
            WL1, WT1 = world_transforms(peer_clip.skeleton.parents, T1, R1, S1)
            dp = WT1[:, pj] - WT0[:, oj]
            origin = np.sqrt(np.sum(dp * dp, axis=-1))
            worst = origin
            dL = WL1[:, pj] - WL0[:, oj]
            for axis in range(3):
                v = dp + virtual_distance_m * dL[..., :, axis]
                worst = np.maximum(worst, np.sqrt(np.sum(v * v, axis=-1)))
            angle = np.degrees(quat.angle(quat.normalize(R0[:, oj]), quat.normalize(R1[:, pj])))
            pos = max(pos, float(worst.max(initial=0.0)))
            joint = max(joint, float(origin.max(initial=0.0)))
            rot = max(rot, float(angle.max(initial=0.0)))
        weights_max = None
        peer_weights = {owner[ch.node]: ch.track for ch in peer_channels if ch.path == "weights" and ch.node in owner}
        for ch in anim.channels:
            if ch.path != "weights":
                continue
            want = evaluate(ch.track, times)
            got_track = peer_weights.get(ch.node)
            if got_track is not None:
                got = evaluate(got_track, times)
            else:
                candidates = [o for o, n in sorted(owner.items()) if n == ch.node and "mesh" in output.doc["nodes"][o]]
                default = output.default_weights(candidates[0]) if candidates else None
                if default is None or default.shape != want.shape[1:]:
                    default = np.zeros(want.shape[1])
                got = np.broadcast_to(default, want.shape)
            err = float(np.max(np.abs(want - got))) if want.size else 0.0
            weights_max = err if weights_max is None else max(weights_max, err)
        keys_moving = 0
        present = set()
        for ch in peer_channels:
            n = owner.get(ch.node) if ch.path == "weights" else inverse.get(ch.node)
            if n is not None and (n, ch.path) in moving[a]:
                keys_moving += ch.keys
                present.add((n, ch.path))
        clips.append(
            ClipFigures(
                anim.name,
                len(times),
                keys_moving,
                sum(ch.keys for ch in peer_channels),
                len(moving[a] - present),
                pos,
                joint,
                rot,
                weights_max,
            )
        )
    rest_mismatches = 0
    if out_skeleton is not None and original.animations:
        o_rest = original.animations[0].clip.skeleton.rest_pose()
        p_rest = out_skeleton.rest_pose()
        rest_mismatches = sum(not _same_rest(o_rest, j, p_rest, matched_joint[j]) for j in compared)
    if unmatched:
        names = original.animations[0].clip.skeleton.names
        notes.append(f"moving nodes missing from the output (not measured): {[names[j] for j in sorted(unmatched)]}")
    return FileFigures(clips, output.anim_bytes, output.file_bytes, len(unmatched), rest_mismatches, notes)


def has_moving_animation(original: GltfFile) -> bool:
    return any(moving_targets(original).values())


def mib(n_bytes: float) -> str:
    return f"{n_bytes / 2**20:.1f}"
