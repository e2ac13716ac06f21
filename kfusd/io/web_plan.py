"""How a clip's animation keys are stored for the web (``--quantize``, the default for glTF, and ``--meshopt``),
decided before anything is written so the report can include it: the storage of each track within the clip's
error budget as three.js plays it (and as a spec reader does), the channels three.js plays at their node's rest
value, the key times' EXPONENTIAL bits. Pure: takes a clip and the nodes' rest values, returns a
:class:`WebPlan`; the glTF writer (:mod:`kfusd.io.gltf_write`) applies it."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from kfusd.model import Clip, Interpolation, Kind, Storage, Track
from kfusd.points import PointSet


@dataclass(frozen=True)
class WebStorage:
    """Opt-in storage for web delivery (issue 18). Without it (or with both flags off) the writer writes exactly
    what it always did, byte for byte.

    ``quantize``: rotation outputs as normalized BYTE/SHORT and weights as normalized (UNSIGNED_)BYTE/SHORT where
    three.js plays them within the budget, translations and scales FLOAT with low mantissa bits zeroed (see
    :mod:`kfusd.io.gltf_quantize`). ``meshopt``: animation data in EXT_meshopt_compression bufferViews (ATTRIBUTES
    mode, extension required), the QUATERNION filter for rotations and EXPONENTIAL for translations and scales at
    the fewest bits within the budget; key times are compressed losslessly.

    The budget of a clip is the world-space error quantization may add (metres; joints and virtual points, as
    three.js plays the file): ``budget_m``, else what the clip's provenance leaves of its bound
    (``prior.max_error_m - prior.error_m``; nothing without a bound). The writer measures the quantized clip as
    three.js plays it, keeps the quantization only within the budget, and adds the measured deviation to the
    recorded ``error_m`` (so a later run spends only what is left)."""

    quantize: bool = False
    meshopt: bool = False
    budget_m: float | None = None
    """World-space error quantization may add per clip, metres; None: from the clip's provenance."""
    weight_budget: float | None = None
    """Weight error quantization may add; None: 0.001 less the clip's recorded weights error."""
    virtual_distance_m: float = 0.1
    """Distance of the virtual points (metres) the budget is measured on, as in the core's metric."""
    rest: Mapping[int, tuple[np.ndarray, np.ndarray, np.ndarray] | None] | None = None
    """Per joint index of the clip's skeleton, the (translation, rotation xyzw, scale) three.js holds for the node
    when no channel animates it: the node's JSON values as written, unnormalized (:func:`node_rest`; None for a
    node with a ``matrix``). Given, a translation, rotation or scale track that three.js plays within its share of
    the budget as that constant is planned **at rest** (:attr:`WebPlan.at_rest`) and its channel is not written:
    the measured deviation includes it. None: every channel is written."""

    @property
    def active(self) -> bool:
        return self.quantize or self.meshopt


DEFAULT_WEIGHT_BOUND = 0.001


@dataclass
class WebPlan:
    """How one clip is stored for the web (:func:`plan_web`), decided before anything is written so that the
    report can include it."""

    clip: Clip
    """The clip, its provenance (``prior.error_m``, ``weights_error``) raised by the measured deviation."""
    tracks: dict[str, object] = field(default_factory=dict)
    """Per track id the chosen :class:`kfusd.io.gltf_quantize.Quantized` (empty: stored as it is)."""
    deviation_m: float = 0.0
    """Worst world distance three.js's playback of the stored keys lies from the float keys, metres (joints and
    virtual points, or the point set given to :func:`plan_web`), at the measured times and their midpoints."""
    joint_deviation_m: float = 0.0
    """The same for the joint origins alone, metres."""
    weights_deviation: float = 0.0
    """Worst weight difference, weight units."""
    budget_m: float = 0.0
    """The error quantization was allowed to add, metres."""
    time_bits: int = 0
    """EXPONENTIAL mantissa bits of the key times (``--meshopt``; 0: times stored exactly)."""
    notes: list[str] = field(default_factory=list)
    at_rest: dict[str, np.ndarray] = field(default_factory=dict)
    """Per track id planned at rest (see :attr:`WebStorage.rest`), the node's value three.js holds instead (the
    deviation was measured with it): the writer writes no channel for these tracks."""

    def storage(self) -> dict[str, str]:
        """Per planned track id, its storage as the report names it (``int16_norm``, ``float32+exponential14``,
        ``float32+mantissa12`` for zeroed mantissa bits, ``int16n+lattice12`` for a SHORT rotation whose stored
        integers keep 12 significant bits (:func:`kfusd.io.gltf_quantize.coarser`), ``rest`` for a channel not
        written because three.js plays the node's own value within the budget)."""
        out = {}
        for i, q in self.tracks.items():
            if i in self.at_rest:
                out[i] = "rest"
                continue
            name = q.storage.value  # type: ignore[attr-defined]
            if q.filter != "NONE":  # type: ignore[attr-defined]
                name += f"+{q.filter.lower()}{q.bits}"  # type: ignore[attr-defined]
            elif q.bits and q.storage == Storage.INT16_NORM:  # type: ignore[attr-defined]
                name += f"+lattice{16 - q.bits}"  # type: ignore[attr-defined]
            elif q.bits:  # type: ignore[attr-defined]
                name += f"+mantissa{23 - q.bits}"  # type: ignore[attr-defined]
            out[i] = name
        return out


def plan_web(
    clip: Clip,
    web: WebStorage,
    times: np.ndarray,
    points: PointSet | None = None,
    *,
    only: list[Track] | None = None,
) -> WebPlan:
    """The storage of each track of ``clip`` (or of the tracks ``only``) within the web budget (see
    :class:`WebStorage`), measured as three.js plays it at ``times`` (seconds: the original's sample times) and
    their midpoints, on the joints and virtual points or on ``points`` (the mesh bound's point set). No
    quantization (an empty plan, the clip as it is) when there is no budget or the measured deviation breaks it
    even at 1/4096 of the first tolerances; the joint origins are held to the budget too."""

    from kfusd.io import gltf_quantize as gq
    from kfusd.io import three_playback as tp

    notes: list[str] = []
    prior = clip.prior or {}
    budget = web.budget_m
    if budget is None:
        bound, spent = prior.get("max_error_m"), prior.get("error_m")
        budget = bound - spent if bound is not None and spent is not None else 0.0
    wbudget = web.weight_budget
    if wbudget is None:
        wbudget = DEFAULT_WEIGHT_BOUND - (prior.get("weights_error") or 0.0)
    # CUBICSPLINE tracks keep float storage and exact times (three.js's cubic interpolant is not modelled)
    tracks = [t for t in (clip.tracks if only is None else only) if t.interpolation != Interpolation.CUBICSPLINE]
    if not tracks or budget <= 0:
        notes.append(f"{clip.name}: no error budget left for quantization; keys stored as they were")
        return WebPlan(clip, notes=notes)
    times = np.unique(np.concatenate([np.asarray(times, dtype=np.float64)] + [t.times for t in tracks]))
    times = np.sort(np.concatenate([times, (times[1:] + times[:-1]) / 2])) if len(times) > 1 else times
    wbudget = max(wbudget, 0.0)
    tolerance = gq.channel_tolerances(clip, times, budget, web.virtual_distance_m, wbudget, points)
    # the shares assume every channel's worst case at once; errors of many channels rarely add like that, so
    # the tolerances are scaled up as far as the measured deviation (three.js's playback) allows
    chain = max(1, gq.longest_chain(clip))
    meter = tp.ThreeMeter(clip, times, web.virtual_distance_m, points=points)
    screen = gq.screening_meter(meter)
    quantizers = {t.id: gq.TrackQuantizer(t, meshopt=web.meshopt, integers=web.quantize) for t in tracks}
    rest_rows = _rest_rows(tracks, quantizers, _rest_values(clip, tracks, web.rest))

    def within(dev: tp.Deviation) -> bool:
        return dev.position_m <= budget and dev.joint_m <= budget and dev.weights <= wbudget

    found = None
    for factor in sorted({float(2**k) for k in range(-12, int(np.log2(chain)) + 2)}, reverse=True):
        plan = {t.id: quantizers[t.id].choose(tolerance[t.id] * factor) for t in tracks}
        at_rest = _at_rest(clip, tracks, rest_rows, tolerance, factor)
        for rest in ([at_rest] if at_rest else []) + [{}]:
            trial = {**plan, **rest}
            played = {i: q.played[:, 0] for i, q in trial.items()}
            # a subset of the times first: a plan it breaks breaks the whole set too (cheap rejections)
            if screen is not meter and not within(screen.deviation(played)):
                continue
            dev = meter.deviation(played)
            if within(dev):
                dev = tp.played_and_read(meter, played)  # as a spec reader plays it too (kfusd check)
            if within(dev):
                found = trial, dev, {i: q.played[0, 0] for i, q in rest.items()}
                break
        if found is not None:
            break
    if found is None:
        notes.append(f"{clip.name}: quantization did not stay within {budget * 1e3:.4g} mm; keys stored as float")
        return WebPlan(clip, budget_m=budget, notes=notes)
    plan, dev, at_rest_values = found
    time_bits = 0
    if web.meshopt:
        time_bits, dev = _time_bits(tracks, plan, budget, wbudget, dev, meter, screen)
        if time_bits:
            for t in tracks:
                rows, decoded = gq.exponential_times(t.times, time_bits)  # type: ignore[misc]
                plan[t.id].time_rows, plan[t.id].times = rows, decoded  # type: ignore[attr-defined]
    # what the equal shares left unused, spent one storage step at a time where three.js's playback allows (tracks
    # stored as their node's rest value stay so)
    key_times = {t.id: plan[t.id].times for t in tracks if plan[t.id].times is not None}
    steppable = {i: q for i, q in quantizers.items() if i not in at_rest_values}
    # --meshopt: the steps tried at all times where that costs little (screened, those that broke the budget at all
    # times were undone and the budget left unspent: FULL_REFINE_WORK)
    trials = meter if web.meshopt and gq.refine_at_all_times(meter) else screen
    plan, dev = gq.refine(steppable, plan, meter, budget, wbudget, key_times, trials)
    if web.quantize and not web.meshopt:  # the bytes are set: what budget is left, spent on the gzip size
        plan, dev = _coarse_rotations(steppable, plan, dev, meter, budget, wbudget, key_times, trials)
    result = WebPlan(clip, plan, dev.position_m, dev.joint_m, dev.weights, budget, time_bits, notes, at_rest_values)
    kinds: dict[str, int] = {f"times+exponential{time_bits}": len(tracks)} if time_bits else {}
    for name in result.storage().values():
        kinds[name] = kinds.get(name, 0) + 1
    notes.append(
        f"{clip.name}: stored for the web ({', '.join(f'{n} x{k}' for n, k in sorted(kinds.items()))}); three.js "
        f"plays it within {dev.position_m * 1e3:.4g} mm (weights {dev.weights:.3g}) of the float keys, budget "
        f"{budget * 1e3:.4g} mm"
    )
    if clip.prior is not None:
        new_prior = dict(clip.prior)
        new_prior["error_m"] = float(new_prior["error_m"]) + dev.position_m
        if new_prior.get("weights_error") is not None:
            new_prior["weights_error"] = float(new_prior["weights_error"]) + dev.weights
        result.clip = dataclasses.replace(clip, prior=new_prior)
    return result


def _coarse_rotations(
    quantizers: dict, plan: dict, dev: object, meter: object, budget: float, wbudget: float, key_times: dict,
    trials: object
) -> tuple[dict, object]:  # fmt: skip
    """The default output's ``plan`` (its bytes refined) with SHORT rotations on coarser lattices, low bits of the
    stored integers zeroed (:func:`kfusd.io.gltf_quantize.coarser`), as far as the budget left allows as three.js
    and a spec reader play it (:func:`kfusd.io.gltf_quantize.refine`): the same bytes, a smaller gzip. Kept only
    where the SHORT rotations' bytes deflate smaller than before (else ``plan`` and ``dev`` as they were)."""
    from kfusd.io import gltf_quantize as gq

    shorts = [i for i, q in plan.items() if i in quantizers and gq.coarser(quantizers[i], q) is not None]
    if not shorts:
        return plan, dev
    coarse, coarse_dev = gq.refine(quantizers, plan, meter, budget, wbudget, key_times, trials, step=gq.coarser)
    if _deflated(coarse, shorts) >= _deflated(plan, shorts):
        return plan, dev
    return coarse, coarse_dev


def _deflated(plan: dict, ids: list[str]) -> int:
    """Bytes of the stored values of tracks ``ids`` of ``plan``, one after the other, deflated (zlib level 9)."""
    import zlib

    data = b"".join(np.ascontiguousarray(plan[i].raw).tobytes() for i in ids)
    return len(zlib.compress(data, 9))


REST_MATCH = 1e-6
"""How close (per component, channel units) every key of a track must be to its node's rest for
:func:`layered_targets` to count the track as holding the rest."""


def layered_targets(
    doc: dict, clips: Sequence[Clip] | None = None, joint_nodes: list[int] | None = None
) -> set[tuple[int, str]]:
    """The (node, path) targets that more than one animation of ``doc`` animates. A page may play those
    animations at once (two ``AnimationAction``s at weight 1): three.js's ``PropertyMixer`` then averages their
    values, so a channel of one of them that holds the node's rest is not the same as no channel (see
    :func:`node_rest`). With the document's ``clips`` (as read; ``joint_nodes[j]`` is joint j's node), a target
    every one of whose tracks holds the node's rest (within :data:`REST_MATCH`) is left out: any mix of them is
    the rest, with or without a channel."""
    seen: dict[tuple[int, str], int] = {}
    layered: set[tuple[int, str]] = set()
    for a, anim in enumerate(doc.get("animations") or []):
        channels = anim.get("channels") if isinstance(anim, dict) else None
        for channel in channels if isinstance(channels, list) else []:
            target = channel.get("target") if isinstance(channel, dict) else None
            if not isinstance(target, dict) or not isinstance(target.get("node"), int):
                continue
            key = (target["node"], target.get("path"))
            if seen.setdefault(key, a) != a:  # type: ignore[arg-type]
                layered.add(key)  # type: ignore[arg-type]
    if clips is None or joint_nodes is None or not layered:
        return layered
    rest = node_rest(doc, joint_nodes)
    moving: set[tuple[int, str]] = set()
    for clip in clips:
        for t in clip.tracks:
            key = (joint_nodes[t.joint], t.kind.value) if 0 <= t.joint < len(joint_nodes) else None
            if key not in layered or t.kind not in REST_SLOT:
                continue
            node = rest.get(t.joint)
            value = None if node is None else node[REST_SLOT[t.kind]]
            held = value is not None and t.interpolation != Interpolation.CUBICSPLINE
            if not held or not np.all(np.abs(np.asarray(t.values) - value) <= REST_MATCH):
                moving.add(key)  # type: ignore[arg-type]
    return layered & moving


def node_rest(
    doc: dict, joint_nodes: list[int], layered: set[tuple[int, str]] | None = None
) -> dict[int, tuple[np.ndarray, np.ndarray, np.ndarray] | None]:
    """Per joint index (``joint_nodes[j]`` is its node), the (translation, rotation xyzw, scale) three.js holds
    for the node when no channel animates it: the JSON values as written (rotation not normalized), the glTF
    defaults where absent; None for a node with a ``matrix`` or values kfusd cannot read (see
    :attr:`WebStorage.rest`). ``layered`` (:func:`layered_targets`): the value of a (node, path) in it is None
    (its channel is never planned at rest: playing clips layered, three.js would average without it)."""
    nodes = doc.get("nodes") or []
    defaults = (("translation", 3, (0.0, 0.0, 0.0)), ("rotation", 4, (0.0, 0.0, 0.0, 1.0)), ("scale", 3, (1.0,) * 3))
    out: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray] | None] = {}
    for j, n in enumerate(joint_nodes):
        node = nodes[n] if 0 <= n < len(nodes) and isinstance(nodes[n], dict) else None
        if node is None or "matrix" in node:
            out[j] = None
            continue
        values = []
        for key, size, default in defaults:
            v = node.get(key, default)
            ok = isinstance(v, (list, tuple)) and len(v) == size
            ok = ok and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in v)
            values.append(np.asarray(v, dtype=np.float64) if ok else None)
        out[j] = None if any(v is None or not np.all(np.isfinite(v)) for v in values) else tuple(values)  # type: ignore
        if out[j] is not None and layered:
            out[j] = tuple(None if (n, key) in layered else v for (key, _, _), v in zip(defaults, values, strict=True))
    return out


REST_SLOT = {Kind.TRANSLATION: 0, Kind.ROTATION: 1, Kind.SCALE: 2}
"""Where a channel kind's value sits in a node's rest (translation, rotation, scale)."""


def _rest_values(clip: Clip, tracks: list[Track], rest: Mapping | None) -> dict[str, np.ndarray]:
    """Per track id of ``tracks`` (translation, rotation, scale of a joint whose rest is known), the value
    three.js holds for the node without the channel."""
    if not rest:
        return {}
    out = {}
    for t in tracks:
        node = rest.get(t.joint) if t.joint >= 0 and t.kind in REST_SLOT else None
        if node is not None and t.interpolation != Interpolation.CUBICSPLINE and node[REST_SLOT[t.kind]] is not None:
            out[t.id] = node[REST_SLOT[t.kind]]
    return out


def _rest_rows(
    tracks: list[Track], quantizers: dict[str, object], rest_of: dict[str, np.ndarray]
) -> dict[str, tuple[np.ndarray, float]]:
    """Per track id with a rest value (:func:`_rest_values`), the keys playing that value at the track's key times
    and their deviation as three.js plays them (channel units)."""
    out = {}
    for t in tracks:
        value = rest_of.get(t.id)
        if value is not None:
            rows = np.broadcast_to(value, t.values.shape).astype(np.float64)
            out[t.id] = rows, quantizers[t.id].deviation(rows)  # type: ignore[attr-defined]
    return out


def _at_rest(
    clip: Clip,
    tracks: list[Track],
    rest_rows: dict[str, tuple[np.ndarray, float]],
    tolerance: dict[str, float],
    factor: float,
) -> dict[str, object]:
    """Per track id that three.js plays within its tolerance (``tolerance[id] * factor``, channel units) as the
    node's rest value (``rest_rows``: :func:`_rest_rows`): a :class:`kfusd.io.gltf_quantize.Quantized` playing
    that value at its key times. Only where the channels left keep the clip's time range (three.js's clip
    duration, kfusd's sample times) and at least one channel of the clip is written."""
    from kfusd.io import gltf_quantize as gq

    found: dict[str, object] = {}
    for t in tracks:
        if t.id not in rest_rows:
            continue
        rows, deviation = rest_rows[t.id]
        if deviation <= tolerance[t.id] * factor:
            found[t.id] = gq.Quantized(Storage.FLOAT32, rows[:, None].astype(np.float32), rows[:, None], deviation)
    if not found:
        return {}
    kept = [t for t in clip.tracks if t.id not in found]
    if not kept:
        del found[clip.tracks[0].id]
        kept = [clip.tracks[0]]
    span = (min(float(t.times[0]) for t in clip.tracks), max(float(t.times[-1]) for t in clip.tracks))
    if (min(float(t.times[0]) for t in kept), max(float(t.times[-1]) for t in kept)) != span:
        return {}
    return found


def _time_bits(
    tracks: list, plan: dict, budget: float, wbudget: float, without: object, meter: object, screen: object = None
) -> tuple[int, object]:
    """The fewest EXPONENTIAL mantissa bits (10..22) for every key time of the clip such that three.js plays the
    quantized clip, times included, within the budget (and a spec reader too: :func:`played_and_read`), with its
    :class:`kfusd.io.three_playback.Deviation`; (0, ``without``) when none does. ``meter``: the clip's
    :class:`kfusd.io.three_playback.ThreeMeter`; ``screen``: one at a subset of its times
    (:func:`kfusd.io.gltf_quantize.screening_meter`), where the fewest bits are searched first (a subset's
    deviation is at most the whole set's, so no fewer bits can hold at all times), then checked upwards at all."""
    from kfusd.io import gltf_quantize as gq
    from kfusd.io import three_playback as tp

    played = {i: q.played[:, 0] for i, q in plan.items()}
    screen = meter if screen is None else screen

    def within(dev: tp.Deviation) -> bool:
        return dev.position_m <= budget and dev.joint_m <= budget and dev.weights <= wbudget

    def key_times(bits: int) -> dict | None:
        out = {}
        for t in tracks:
            got = gq.exponential_times(t.times, bits)
            if got is None:
                return None
            out[t.id] = got[1]
        return out

    def measure(bits: int) -> object | None:
        times = key_times(bits)
        if times is None:
            return None
        dev = tp.played_and_read(meter, played, times)  # type: ignore[arg-type]
        return dev if within(dev) else None

    def screened(bits: int) -> bool:
        times = key_times(bits)
        return times is not None and within(screen.deviation(played, times))  # type: ignore[attr-defined]

    lo, hi = 10, 22
    while lo < hi:  # the fewest bits the screen allows
        mid = (lo + hi) // 2
        if screened(mid):
            hi = mid
        else:
            lo = mid + 1
    if screen is not meter and not screened(lo):
        return 0, without
    for bits in range(lo, 23):
        got = measure(bits)
        if got is not None:
            return bits, got
    return 0, without
