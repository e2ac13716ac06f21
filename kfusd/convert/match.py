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

import numpy as np

from kfusd.convert.rig import reorient, scale_units
from kfusd.convert.to_usd import _prim_name, joint_paths, time_codes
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
