"""Match a converted clip to its source across formats, the way the writers name things, so that it can be measured.

A clip written by :func:`~kfusd.convert.write_usd` or :func:`~kfusd.convert.write_gltf` (by ``kfusd convert``,
or by ``kfusd compress`` to another format) has the source's joints under other names and its tracks under
other ids: the glTF writer names each node after the last part of the joint's name ("Hips/Spine" -> "Spine"),
the USD writer gives each joint its path of valid identifiers ("Hips/Spine", siblings made unique with "_2"),
and track ids are the reader's own ("anim0/ch3", "/clip/Animation.rotations:Hips"). Lengths are in the
output's units (glTF: metres), a Z-up source is turned Y-up in glTF, glTF times start at 0 or later, and USD
plays the source's sample k at time code k (a BVH "Frame Time: .0083333" at 120 time codes per second).

:func:`in_source_terms` undoes that: joints are matched by their path of names (as the writer for the asset's
format spells them), and the asset's clip is rebuilt on the source's joint order and track ids, in the source's
units, up axis and time (a USD time code back to the source time it was written for), with its own rest pose
and keys (values as a player decodes them, after storage).
Channels that the asset animates and the source does not are compared with the source's rest value.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np

from kfusd.convert.rig import reorient, scale_units
from kfusd.convert.to_usd import _prim_name, joint_paths, time_codes
from kfusd.io.gltf_read import load_container, node_forest
from kfusd.metric import stored_clip
from kfusd.model import Clip, Interpolation, Kind, Skeleton, Storage, Track


class Mismatch(ValueError):
    """The asset is not a conversion of the source (the message says what differs, in one line)."""


def expected_clip_name(source: Clip, fmt: str) -> str:
    """The name a reader gives the clip after the writer for ``fmt`` ("usd" or "gltf") wrote ``source``: the
    glTF animation keeps the clip's name; USD's is the SkelAnimation's path ``/<clip>/Animation``."""
    return f"/{_prim_name(source.name, 'Clip')}/Animation" if fmt == "usd" else source.name


def joint_keys(skeleton: Skeleton, fmt: str, *, written: bool) -> list[str]:
    """Each joint's path of names as the writer for ``fmt`` spells it: for a skeleton that writer will write
    (``written=False``) or one read from its output (``written=True``), so that both sides compare equal."""
    if fmt == "usd":
        return joint_paths(skeleton) if not written else list(skeleton.names)
    leaves = [j.name.rsplit("/", 1)[-1] or j.name for j in skeleton.joints]
    out: list[str] = []
    for leaf, joint in zip(leaves, skeleton.joints, strict=True):
        out.append(leaf if joint.parent < 0 else f"{out[joint.parent]}/{leaf}")
    return out


def in_source_terms(asset: Clip, fmt: str, source: Clip) -> tuple[Clip, Clip]:
    """``(source', asset')`` for :class:`~kfusd.metric.ErrorMeter`: ``asset`` (read from a file of format ``fmt``
    that the writers made from ``source``) on ``source``'s skeleton order, track ids, units, up axis and times,
    its values already decoded from storage (measure it with ``already_stored=True``); ``source'`` is ``source``
    plus one-key rest tracks for the channels only the asset animates. Raises :class:`Mismatch`."""
    expected = expected_clip_name(source, fmt)
    if asset.name != expected and _prim_name(asset.name, "Clip") != _prim_name(source.name, "Clip"):  # round trips
        raise Mismatch(f"animation {asset.name!r} is not {source.name!r} (kfusd convert names it {expected!r})")
    want = joint_keys(source.skeleton, fmt, written=False)
    have = joint_keys(asset.skeleton, fmt, written=True)
    where: dict[str, list[int]] = {}
    for a, key in enumerate(have):
        where.setdefault(key, []).append(a)
    mapping: list[int] = []
    for j, key in enumerate(want):
        if not where.get(key):
            raise Mismatch(f"joint {source.skeleton.names[j]!r} has no counterpart {key!r}")
        mapping.append(where[key].pop(0))
    unmatched = sorted(set(range(len(asset.skeleton))) - set(mapping))
    if unmatched:
        raise Mismatch(f"joint {asset.skeleton.names[unmatched[0]]!r} is not in the source")
    back = {a: j for j, a in enumerate(mapping)}

    # the asset in the source's time, units and up axis (undoing what the writer did), values as played
    played = stored_clip(asset)
    times = source.sample_times()
    if fmt == "usd" and len(times):  # USD plays the source's sample k at time code k (frame grid) or t * tcps
        tcps, codes = time_codes(times, source.frame_rate)
        played = played.with_tracks([replace(t, times=np.interp(t.times * tcps, codes, times)) for t in played.tracks])
    elif len(times) and times[0] < 0:  # the glTF writer shifted the clip to start at 0
        played = played.with_tracks([replace(t, times=t.times + times[0]) for t in played.tracks])
    played = scale_units(played, played.skeleton.meters_per_unit / source.skeleton.meters_per_unit)
    played = reorient(played, source.skeleton.up_axis)

    joints = [
        replace(played.skeleton.joints[a], name=joint.name, parent=joint.parent)
        for a, joint in zip(mapping, source.skeleton.joints, strict=True)
    ]
    skeleton = replace(played.skeleton, joints=joints)
    ids = {(t.joint, t.kind): t.id for t in source.tracks if t.kind != Kind.WEIGHTS}
    source_weights = [t for t in source.tracks if t.kind == Kind.WEIGHTS]
    asset_weights = [t for t in played.tracks if t.kind == Kind.WEIGHTS]
    if [t.components for t in asset_weights] != [t.components for t in source_weights]:
        raise Mismatch(
            f"morph weights differ: {sum(t.components for t in asset_weights)} weights in "
            f"{len(asset_weights)} track(s), the source has {sum(t.components for t in source_weights)} "
            f"in {len(source_weights)}"
        )
    weight_ids = iter(t.id for t in source_weights)
    tracks: list[Track] = []
    added: list[Track] = []
    rest = dict(zip((Kind.TRANSLATION, Kind.ROTATION, Kind.SCALE), source.skeleton.rest_pose(), strict=True))
    for t in played.tracks:
        if t.kind == Kind.WEIGHTS:
            tracks.append(replace(t, id=next(weight_ids), group="", joint=-1))
            continue
        j = back[t.joint]
        track_id = ids.get((j, t.kind))
        if track_id is None:  # the source leaves this channel at rest: compare with that
            track_id = f"{source.skeleton.names[j]}/{t.kind.value} (rest)"
            value = np.asarray(rest[t.kind][j], dtype=np.float64)[None]
            added.append(Track(track_id, j, t.kind, source.sample_times()[:1], value, Interpolation.LINEAR))
        tracks.append(replace(t, id=track_id, group="", joint=j, storage=Storage.FLOAT32))
    source_plus = source.with_tracks(list(source.tracks) + added) if added else source
    return source_plus, replace(played, name=source.name, skeleton=skeleton, tracks=tracks)


# ------------------------------------------------------------------- glTF processed by other tools (issue 18.6)


def gltf_joint_keys(path: str | Path) -> list[str]:
    """Per joint of a clip the glTF reader reads from ``path`` (its node order, see
    :func:`kfusd.io.gltf_read.node_forest`), a key that other tools' rewrites keep: the node's name where it is
    unique in the file, else ``<parent key>/<name>#<k>`` with k its rank among its siblings of that name (unnamed
    nodes have the name ""; roots in scene order). gltfpack and gltf-transform renumber, reorder and add nodes,
    but keep names."""
    path = Path(path)
    doc = load_container(path).doc
    order, parent = node_forest(path, doc)
    nodes = doc.get("nodes") or []
    names = [n.get("name") if isinstance(n.get("name"), str) else "" for n in nodes]
    counts: dict[str, int] = {}
    for name in names:
        counts[name] = counts.get(name, 0) + 1
    keys = [""] * len(nodes)
    seen: dict[tuple[int, str], int] = {}
    for n in order:  # parents precede children, siblings in file order
        name = names[n]
        if name and counts[name] == 1:
            keys[n] = name
        else:
            rank = seen.get((parent[n], name), 0)
            seen[(parent[n], name)] = rank + 1
            keys[n] = f"{keys[parent[n]] if parent[n] >= 0 else ''}/{name}#{rank}"
    return [keys[n] for n in order]


def processed_clip_pairs(assets: list[Clip], sources: list[Clip]) -> list[tuple[Clip, Clip]]:
    """``(asset, source)`` per clip of SOURCE: by animation name, or by position where the names are the reader's
    defaults ("animation 3") or repeated. Raises :class:`Mismatch` when SOURCE has a clip the asset lacks."""
    by_name = {c.name: c for c in assets}
    names_usable = len(by_name) == len(assets) and len({c.name for c in sources}) == len(sources)
    pairs = []
    for i, src in enumerate(sources):
        if names_usable and src.name in by_name:
            pairs.append((by_name[src.name], src))
        elif i < len(assets) and (not names_usable or src.name.startswith("animation ")):
            pairs.append((assets[i], src))
        else:
            raise Mismatch(f"animation {src.name!r} of the source is not in the file")
    return pairs


def processed_terms(asset: Clip, asset_keys: list[str], source: Clip, source_keys: list[str]) -> tuple[Clip, Clip]:
    """``(source', asset')`` for :class:`~kfusd.metric.ErrorMeter`, for a glTF that another tool (gltfpack,
    gltf-transform) rewrote from a glTF version of ``source``: joints matched by :func:`gltf_joint_keys`, the
    asset's clip rebuilt on ``source``'s joint order and track ids, values as a player decodes them (measure with
    ``already_stored=True``). The asset may have nodes the source lacks where no source joint lies below them
    (gltfpack moves each mesh into a new child node); morph weights animated on such a node count for its nearest
    matched ancestor (gltfpack retargets them there). Channels the tool dropped play the asset's rest value, those
    only the asset animates are compared with the source's rest value. Raises :class:`Mismatch`."""
    where: dict[str, int] = {}
    for a, key in enumerate(asset_keys):
        where.setdefault(key, a)
    mapping: list[int] = []
    for j, key in enumerate(source_keys):
        if key not in where:
            raise Mismatch(f"node {source.skeleton.names[j]!r} has no counterpart in the file")
        mapping.append(where[key])
    back = {a: j for j, a in enumerate(mapping)}
    parents = asset.skeleton.parents
    for j, a in enumerate(mapping):  # an extra node above a matched one would move it unseen
        want = source.skeleton.joints[j].parent
        if int(parents[a]) != (mapping[want] if want >= 0 else -1):
            raise Mismatch(f"node {source.skeleton.names[j]!r} has another parent in the file")

    def matched(a: int) -> int:
        while a >= 0 and a not in back:
            a = int(parents[a])
        return back.get(a, -1)

    played = stored_clip(asset)
    joints = [
        replace(played.skeleton.joints[a], name=joint.name, parent=joint.parent)
        for a, joint in zip(mapping, source.skeleton.joints, strict=True)
    ]
    skeleton = replace(played.skeleton, joints=joints)
    ids = {(t.joint, t.kind): t for t in source.tracks}
    rest = dict(zip((Kind.TRANSLATION, Kind.ROTATION, Kind.SCALE), source.skeleton.rest_pose(), strict=True))
    tracks: list[Track] = []
    added: list[Track] = []
    used: set[str] = set()
    for t in played.tracks:
        j = back.get(t.joint, -1) if t.kind != Kind.WEIGHTS else matched(t.joint)
        if j < 0:  # TRS of a node only the asset has (a mesh node below the skeleton): moves no source node
            continue
        src = ids.get((j, t.kind))
        if src is None and t.kind == Kind.WEIGHTS:
            raise Mismatch(f"node {source.skeleton.names[j]!r} animates morph weights the source does not animate")
        if src is not None and src.id in used:
            raise Mismatch(f"node {source.skeleton.names[j]!r} has two {t.kind.value} channels in the file")
        if src is not None and src.components != t.components:
            raise Mismatch(f"node {source.skeleton.names[j]!r}: {t.components} morph weights, the source has "
                           f"{src.components}")  # fmt: skip
        if src is None:  # the source leaves this channel at rest: compare with that
            track_id = f"{source.skeleton.names[j]}/{t.kind.value} (rest)"
            value = np.asarray(rest[t.kind][j], dtype=np.float64)[None]
            added.append(Track(track_id, j, t.kind, source.sample_times()[:1], value, Interpolation.LINEAR))
        else:
            track_id = src.id
            used.add(track_id)
        tracks.append(replace(t, id=track_id, group="", joint=j, storage=Storage.FLOAT32))
    source_plus = source.with_tracks(list(source.tracks) + added) if added else source
    return source_plus, replace(played, name=source.name, skeleton=skeleton, tracks=tracks)
