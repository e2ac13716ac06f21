"""Bounded quantization of glTF animation outputs, judged as three.js plays them.

Judged by :mod:`kfusd.io.three_playback` (what three.js r187 shows of normalized integer keys, its slerpFlat and
its compose without normalizing: a key of length ``1 + e`` scales and shears its subtree).

Storage choice per channel (:func:`quantize_track`), cheapest first, given a per-channel tolerance in the channel's
own units (rotation: matrix deviation, dimensionless; translation and scale: absolute per component, in the
node's parent units resp. scale factor; weights: weight units):

- rotation: normalized BYTE, then normalized SHORT (each key's 4 integers are the best of the 16 neighbouring
  lattice points as three.js plays them, not the rounded ones), else FLOAT; with ``meshopt`` the QUATERNION filter
  at the fewest bits (4..16) within the tolerance, then SHORT, then FLOAT through the EXPONENTIAL filter at the
  fewest mantissa bits (17..23), else FLOAT (no BYTE: a few BYTE keys cost a compressed stream of their own);
- weights: normalized UNSIGNED_BYTE, UNSIGNED_SHORT (BYTE, SHORT when a weight is negative), else FLOAT;
- translation and scale stay FLOAT (core glTF allows nothing else) with the most low mantissa bits zeroed that
  keep every key within the tolerance (identical bytes compress better); with ``meshopt`` the EXPONENTIAL
  filter, of its three exponent modes each at its fewest mantissa bits within the tolerance the one that
  compresses smallest.

After the per-channel choice at a uniformly scaled tolerance, :func:`refine` steps single tracks cheaper while the
whole clip as three.js plays it stays within the budget.

Tolerances come from a world-space budget (:func:`channel_tolerances`), and
:class:`kfusd.io.three_playback.ThreeMeter` measures a whole quantized clip as three.js plays it (forward kinematics
with the unnormalized compose) against the float clip, at given times: the writer keeps quantization only where
that measured deviation is within the budget.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from kfusd.interpolate import evaluate
from kfusd.io.three_playback import (
    NORM_MAX,
    Deviation,
    ThreeMeter,
    played_and_read,
    three_dequantize,
    three_play,
    three_rotation_matrix,
)
from kfusd.kinematics import local_pose, world_transforms
from kfusd.model import Clip, Interpolation, Kind, Storage, Track
from kfusd.points import PointSet

NORM_DTYPE = {Storage.INT8_NORM: np.int8, Storage.UINT8_NORM: np.uint8, Storage.INT16_NORM: np.int16,
              Storage.UINT16_NORM: np.uint16}  # fmt: skip
EXPONENTIAL_MODES = ("Separate", "SharedVector", "SharedComponent")
"""Exponent sharing of the EXPONENTIAL filter tried per translation or scale channel (meshoptimizer's names): an
exponent per component, one per key (the largest of its components: near-zero components cost no bits), one per
component over all keys (fixed point: slow motion leaves small deltas, which compress well)."""
ROTATION_EXPONENTIAL = "exponentialSharedVector"
"""With meshopt, a rotation finer than the QUATERNION filter at 16 bits allows stays FLOAT through the EXPONENTIAL
filter, one exponent per key (components within [-1, 1]: fixed point at the mantissa's bits)."""
ROTATION_EXPONENTIAL_BITS = (17, 23)
"""Mantissa bits tried for such rotations (below 17 the QUATERNION filter at 16 bits is as fine and smaller)."""
EXPONENTIAL_BITS = (4, 24)
"""Mantissa bits the EXPONENTIAL filter is tried at for translations and scales (fewest, most)."""
# --------------------------------------------------------------------------------------------- lattice


def best_rotation_lattice(unit: np.ndarray, storage: Storage, zeroed: int = 0) -> np.ndarray:
    """Stored integers (N, 4) for unit quaternions (N, 4): of the 16 lattice points around ``unit * max``, the
    one whose matrix as three.js plays it deviates least from the rotation (ties: the rounded point). ``zeroed``:
    low bits of every stored integer kept zero (a coarser lattice, multiples of ``2**zeroed``, stored in the same
    type: the same bytes, which deflate smaller), but at +-max itself (a component of length 1 stays exact)."""
    from kfusd.io.gltf_quantize_kernels import best_lattice_points

    m = NORM_MAX[storage]
    signed = storage in (Storage.INT8_NORM, Storage.INT16_NORM)
    lo_lim = -m if signed else 0
    u = np.ascontiguousarray(unit, dtype=np.float64)
    unit_matrix = np.ascontiguousarray(three_rotation_matrix(u / np.linalg.norm(u, axis=-1, keepdims=True)))
    step = float(1 << zeroed)
    return best_lattice_points(u, unit_matrix, float(m), float(lo_lim), 1.0 / m, step).astype(NORM_DTYPE[storage])


def round_mantissa(values: np.ndarray, drop: int) -> np.ndarray:
    """float32 ``values`` with the ``drop`` lowest mantissa bits zeroed, rounding to nearest (ties away)."""
    v = np.ascontiguousarray(values, dtype=np.float32)
    if drop <= 0:
        return v.copy()
    bits = v.view(np.uint32).astype(np.uint64)
    half = np.uint64(1 << (drop - 1))
    mask = np.uint64((0xFFFFFFFF >> drop) << drop)
    out = ((bits + half) & mask).astype(np.uint32).view(np.float32)
    finite = np.isfinite(out) & np.isfinite(v)
    return np.where(finite, out, v)


# --------------------------------------------------------------------------------------------- per channel


@dataclass
class Quantized:
    """How one track is stored: its storage, the stored components (N, K, C) and what three.js plays."""

    storage: Storage
    raw: np.ndarray
    """(N, K, C) stored components; for a meshopt filter, the filter's decoded output (what the accessor holds)."""
    played: np.ndarray
    """(N, K, C) float64 key values as three.js holds them."""
    deviation: float
    """Worst deviation as three.js plays it, at keys and segment midpoints (channel units, see module doc)."""
    filter: str = "NONE"
    """EXT_meshopt_compression filter the writer applies: NONE, QUATERNION or EXPONENTIAL."""
    bits: int = 0
    """The filter's bit depth (QUATERNION: per component; EXPONENTIAL: mantissa), or low mantissa bits zeroed."""
    rows: np.ndarray | None = None
    """With a filter: the filter rows (N, stride) uint8 the writer compresses (they decode to ``raw``)."""
    times: np.ndarray | None = None
    """With filtered key times: the float32 times a client decodes (the writer stores these)."""
    time_rows: np.ndarray | None = None
    """With filtered key times: their EXPONENTIAL filter rows (N, 4) uint8."""
    option: tuple | None = None
    """The :class:`TrackQuantizer` option this is (kind, bits or storage), None for plain FLOAT32."""


def _probe_times(times: np.ndarray) -> np.ndarray:
    t = np.asarray(times, dtype=np.float64)
    if len(t) < 2:
        return t
    return np.sort(np.concatenate([t, (t[1:] + t[:-1]) / 2]))


class TrackQuantizer:
    """The storage options of one track (LINEAR or STEP; CUBICSPLINE stays FLOAT32), each measured once as
    three.js plays it at the keys and segment midpoints; :meth:`choose` picks the cheapest within a tolerance.
    ``integers`` allows normalized integers and zeroed mantissa bits, ``meshopt`` the EXT_meshopt_compression
    filters."""

    def __init__(self, track: Track, *, meshopt: bool = False, integers: bool = True):
        self.track, self.meshopt, self.integers = track, meshopt, integers
        values = np.asarray(track.values, dtype=np.float64)
        if track.kind == Kind.ROTATION:
            values = values / np.linalg.norm(values, axis=-1, keepdims=True)
        self.values = values
        self.probe = _probe_times(track.times)
        self.want = evaluate(track, self.probe)
        if track.kind == Kind.ROTATION:
            self.want_matrix = three_rotation_matrix(self.want / np.linalg.norm(self.want, axis=-1, keepdims=True))
        self._memo: dict[tuple, Quantized] = {}
        f32 = values.astype(np.float32)
        self.plain = Quantized(Storage.FLOAT32, f32[:, None], f32.astype(np.float64)[:, None], 0.0)
        if track.interpolation != Interpolation.CUBICSPLINE and len(values):
            self.plain.deviation = self.deviation(f32.astype(np.float64))

    def deviation(self, played_keys: np.ndarray) -> float:
        """Worst deviation of key values (N, C) as three.js plays them from the float track (channel units)."""
        t = self.track
        got = three_play(t.kind, t.interpolation, t.times, played_keys, self.probe)
        if t.kind == Kind.ROTATION:
            d = three_rotation_matrix(got) - self.want_matrix
            return float(np.sqrt(np.sum(d * d, axis=(-2, -1))).max(initial=0.0))
        return float(np.abs(got - self.want).max(initial=0.0))

    def _option(self, key: tuple) -> Quantized:
        if key not in self._memo:
            self._memo[key] = self._build(key)
            self._memo[key].option = key
        return self._memo[key]

    def _build(self, key: tuple) -> Quantized:
        from kfusd.io import meshopt

        kind, arg = key
        v = self.values
        if kind == "lattice":
            raw = best_rotation_lattice(v, arg)
            return self._normalized(arg, raw)
        if kind == "coarse":  # SHORT rotations with ``arg`` low bits zeroed
            q = self._normalized(Storage.INT16_NORM, best_rotation_lattice(v, Storage.INT16_NORM, arg))
            q.bits = arg
            return q
        if kind == "weights":
            m = NORM_MAX[arg]
            raw = np.clip(np.sign(v) * np.floor(np.abs(v) * m + 0.5), -m, m).astype(NORM_DTYPE[arg])
            return self._normalized(arg, raw)
        if kind == "quaternion":
            rows = meshopt.quaternion_rows(v, arg)
            raw = meshopt.decode_rows(rows, "QUATERNION").view(np.int16).reshape(-1, 4).copy()
            q = self._normalized(Storage.INT16_NORM, raw)
            q.filter, q.bits, q.rows = "QUATERNION", arg, rows
            return q
        if kind.startswith("exponential"):  # "exponential" + an exponent mode of EXPONENTIAL_MODES
            rows = meshopt.exponential_rows(v, arg, kind[len("exponential") :] or "Separate")
            decoded = meshopt.decode_rows(rows, "EXPONENTIAL").view(np.float32).reshape(v.shape).copy()
            played = decoded.astype(np.float64)
            return Quantized(Storage.FLOAT32, decoded[:, None], played[:, None], self.deviation(played),
                             "EXPONENTIAL", arg, rows)  # fmt: skip
        raw = round_mantissa(v, arg)  # "mantissa"
        played = raw.astype(np.float64)
        return Quantized(Storage.FLOAT32, raw[:, None], played[:, None], self.deviation(played), "NONE", arg)

    def _normalized(self, storage: Storage, raw: np.ndarray) -> Quantized:
        played = three_dequantize(raw, storage)
        return Quantized(storage, raw[:, None], played[:, None], self.deviation(played))

    def _fewest(self, kind: str, lo: int, hi: int, tolerance: float, fewest_first: bool = True) -> Quantized | None:
        """The option of ``kind`` with the fewest bits in lo..hi within the tolerance (deviation falls as bits
        rise), or None; with ``fewest_first`` False, the most bits (zeroed mantissa bits: deviation rises)."""
        best = None
        while lo <= hi:
            mid = (lo + hi) // 2
            q = self._option((kind, mid))
            ok = q.deviation <= tolerance
            if ok:
                best = q
            if ok == fewest_first:
                hi = mid - 1
            else:
                lo = mid + 1
        return best

    def _smallest_exponential(self, tolerance: float) -> Quantized | None:
        """Of the EXPONENTIAL filter's exponent modes (:data:`EXPONENTIAL_MODES`), each at its fewest mantissa
        bits (:data:`EXPONENTIAL_BITS`) within the tolerance, the one whose rows compress smallest (ties: the
        first mode); None when no mode fits."""
        from kfusd.io import meshopt

        best: tuple[int, Quantized] | None = None
        for mode in EXPONENTIAL_MODES:
            q = self._fewest("exponential" + mode, *EXPONENTIAL_BITS, tolerance)
            if q is not None and q.rows is not None:
                size = len(meshopt.encode_rows(q.rows))
                if best is None or size < best[0]:
                    best = size, q
        return None if best is None else best[1]

    def choose(self, tolerance: float) -> Quantized:
        """The cheapest option within ``tolerance`` (channel units, see the module doc), else plain FLOAT32."""
        t = self.track
        if t.interpolation == Interpolation.CUBICSPLINE or not tolerance > 0 or not len(self.values):
            return self.plain
        options: list[Callable[[], Quantized | None]] = []  # built only as far as needed (cheapest first)
        if t.kind == Kind.ROTATION:
            if self.integers and not self.meshopt:  # with meshopt, a BYTE rotation costs a stream of its own
                options.append(lambda: self._option(("lattice", Storage.INT8_NORM)))
            if self.meshopt:
                options.append(lambda: self._fewest("quaternion", 4, 16, tolerance))
            if self.integers:
                options.append(lambda: self._option(("lattice", Storage.INT16_NORM)))
            if self.meshopt:
                options.append(lambda: self._fewest(ROTATION_EXPONENTIAL, *ROTATION_EXPONENTIAL_BITS, tolerance))
        elif t.kind == Kind.WEIGHTS:
            lo, hi = float(self.values.min()), float(self.values.max())
            if self.integers and lo >= 0 and hi <= 1:
                options += [
                    lambda: self._option(("weights", Storage.UINT8_NORM)),
                    lambda: self._option(("weights", Storage.UINT16_NORM)),
                ]
            elif self.integers and lo >= -1 and hi <= 1:
                options += [
                    lambda: self._option(("weights", Storage.INT8_NORM)),
                    lambda: self._option(("weights", Storage.INT16_NORM)),
                ]
        else:
            if self.meshopt:
                options.append(lambda: self._smallest_exponential(tolerance))
            if self.integers:
                options.append(lambda: self._fewest("mantissa", 0, 20, tolerance, fewest_first=False))
        for option in options:
            q = option()
            if q is not None and q.deviation <= tolerance:
                return q
        return self.plain


def quantize_track(track: Track, tolerance: float, *, meshopt: bool = False, integers: bool = True) -> Quantized:
    """The cheapest storage of ``track`` within ``tolerance`` as three.js plays it (see :class:`TrackQuantizer`)."""
    return TrackQuantizer(track, meshopt=meshopt, integers=integers).choose(tolerance)


# --------------------------------------------------------------------------------------------- world space


def _reach(
    clip: Clip, times: np.ndarray, virtual_distance_m: float, points: PointSet | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per joint over ``times``: the farthest world distance (scene units) from its origin to a point of its
    subtree (joint origins and their virtual points; with ``points``, also each of those points times its
    weight), the largest world scale of its parent, and its own smallest local scale."""
    parents = clip.skeleton.parents
    mpu = clip.skeleton.error_meters_per_unit
    vd = virtual_distance_m / mpu
    sub = times[:: max(1, len(times) // 64)]
    T, R, S = local_pose(clip, sub)
    WL, WT = world_transforms(parents, T, R, S)
    J = len(parents)
    world_scale = np.linalg.norm(WL, ord=2, axis=(-2, -1))  # (M, J)
    reach = np.zeros(J)
    if J:  # one linear pass over the subtrees (a breadth-first walk per joint was cubic in a chain's depth)
        from kfusd.kinematics import subtree_runs
        from kfusd.kinematics_kernels import subtree_reach

        members, start, size = subtree_runs(parents)
        WT = np.ascontiguousarray(WT, dtype=np.float64)
        subtree_reach(members, start, size, WT, np.ascontiguousarray(world_scale, dtype=np.float64), vd, reach)
    if points is not None:
        reach = np.maximum(reach, _points_reach(parents, WL, WT, points))
    parent_scale = np.array([world_scale[:, p].max() if p >= 0 else 1.0 for p in parents])
    own_scale = np.maximum(np.abs(S).min(axis=(0, 2)), 1e-12)
    return reach, parent_scale, own_scale


def _points_reach(parents: np.ndarray, WL: np.ndarray, WT: np.ndarray, points: PointSet) -> np.ndarray:
    """Per joint, the farthest weighted world distance (scene units) from its origin to a point of ``points``
    attached to it or a descendant, over the poses (M, J, 3, 3), (M, J, 3): how far a rotation of the joint moves
    the mesh the bound covers (a skinned vertex far from its joint moves farther than the joints do)."""
    J = len(parents)
    reach = np.zeros(J)
    for k in range(J):
        pts, w = points.local[k], points.weight[k]
        if not len(pts):
            continue
        world = np.einsum("mab,pb->mpa", WL[:, k], pts) + WT[:, k, None, :]  # (M, P, 3)
        j = k
        while j >= 0:
            d = np.linalg.norm(world - WT[:, j, None, :], axis=-1) * w[None, :]
            reach[j] = max(reach[j], float(d.max(initial=0.0)))
            j = int(parents[j])
    return reach


def longest_chain(clip: Clip) -> int:
    """Most TRS tracks of the clip on one root-to-leaf path of its skeleton."""
    parents = clip.skeleton.parents
    chain = np.zeros(len(parents), dtype=np.int64)
    for t in clip.tracks:
        if t.kind != Kind.WEIGHTS and t.joint >= 0:
            chain[t.joint] += 1
    for j, p in enumerate(parents):
        if p >= 0:
            chain[j] += chain[p]
    return int(chain.max(initial=0))


def channel_tolerances(
    clip: Clip,
    times: np.ndarray,
    budget_m: float,
    virtual_distance_m: float,
    weight_budget: float,
    points: PointSet | None = None,
) -> dict[str, float]:
    """Per track id, a tolerance (channel units) such that the quantization errors of all channels together move
    no joint or virtual point (nor any of ``points``, the point set the bound covers, e.g. mesh vertices) by more
    than ``budget_m`` metres: each channel on a root-to-leaf path gets an equal share of the budget, turned into
    its own units by its subtree's reach and its parent's world scale (first order;
    :func:`kfusd.io.three_playback.three_deviation` checks the result)."""
    mpu = clip.skeleton.error_meters_per_unit
    share = budget_m / mpu / max(1, longest_chain(clip))
    reach, parent_scale, own_scale = _reach(clip, times, virtual_distance_m, points)
    out: dict[str, float] = {}
    for t in clip.tracks:
        if t.kind == Kind.WEIGHTS:
            out[t.id] = weight_budget
        elif t.kind == Kind.ROTATION:
            out[t.id] = share / max(reach[t.joint], 1e-12)
        elif t.kind == Kind.TRANSLATION:
            out[t.id] = share / (np.sqrt(3.0) * parent_scale[t.joint])
        else:
            out[t.id] = share * own_scale[t.joint] / max(reach[t.joint], 1e-12)
    return out


def exponential_times(times: np.ndarray, bits: int) -> tuple[np.ndarray, np.ndarray] | None:
    """Key times (N,) through the EXPONENTIAL filter at ``bits``: (filter rows (N, 4) uint8, the float32 times a
    client decodes), or None when the decoded times are not strictly increasing. An exponent per time: one per
    track (fixed point) saved 78 B on CesiumMan but cost 951 B on cmu_131_01 (bench/quantize_share.py)."""
    from kfusd.io import meshopt

    t32 = np.asarray(times, dtype=np.float32).reshape(-1, 1)
    rows = meshopt.exponential_rows(t32, bits, "Separate")
    decoded = meshopt.decode_rows(rows, "EXPONENTIAL").view(np.float32).reshape(-1).copy()
    if not np.all(np.isfinite(decoded)) or (len(decoded) > 1 and not np.all(np.diff(decoded) > 0)):
        return None
    return rows, decoded


# --------------------------------------------------------------------------------------------- refinement


def cheaper(quantizer: TrackQuantizer, q: Quantized) -> Quantized | None:
    """The next cheaper storage of ``quantizer``'s track after ``q``, one step: rotations with meshopt FLOAT -> the
    EXPONENTIAL filter at 23 mantissa bits, one fewer down to 17 -> the QUATERNION filter at 16 bits (SHORT -> it
    too), then one bit fewer down to 4; without meshopt FLOAT -> SHORT -> BYTE; translations and
    scales EXPONENTIAL one mantissa bit fewer (same exponent mode) down to :data:`EXPONENTIAL_BITS`' least, or one
    more zeroed mantissa bit up to 20. None at the cheapest; weights and CUBICSPLINE tracks are not stepped."""
    t = quantizer.track
    if t.interpolation == Interpolation.CUBICSPLINE or not len(quantizer.values) or t.kind == Kind.WEIGHTS:
        return None
    key = None
    if t.kind == Kind.ROTATION:
        if q.filter == "QUATERNION":
            key = ("quaternion", q.bits - 1) if q.bits > 4 else None
        elif q.filter == "EXPONENTIAL":
            low = q.bits <= ROTATION_EXPONENTIAL_BITS[0]
            key = ("quaternion", 16) if low else (ROTATION_EXPONENTIAL, q.bits - 1)
        elif q.storage == Storage.FLOAT32 and quantizer.meshopt:
            key = (ROTATION_EXPONENTIAL, ROTATION_EXPONENTIAL_BITS[1])
        elif q.storage == Storage.FLOAT32 and quantizer.integers:
            key = ("lattice", Storage.INT16_NORM)
        elif q.storage in (Storage.FLOAT32, Storage.INT16_NORM) and quantizer.meshopt:
            key = ("quaternion", 16)
        elif q.storage == Storage.INT16_NORM and quantizer.integers:
            key = ("lattice", Storage.INT8_NORM)
    elif q.filter == "EXPONENTIAL" and q.option is not None:
        key = (q.option[0], q.bits - 1) if q.bits > EXPONENTIAL_BITS[0] else None
    elif q.filter == "NONE" and q.storage == Storage.FLOAT32 and quantizer.integers:
        key = ("mantissa", q.bits + 1) if q.bits < 20 else None
    return None if key is None else quantizer._option(key)


COARSE_BITS = 8
"""Most low bits :func:`coarser` zeroes in a SHORT rotation's stored integers (8: a lattice of 1/128, twice as
fine as BYTE's 1/127, which the byte steps tried first)."""


def coarser(quantizer: TrackQuantizer, q: Quantized) -> Quantized | None:
    """For the default output's gzip size, after the byte steps (:func:`cheaper`): a rotation stored as SHORT one
    more low bit zeroed in every stored integer (:func:`best_rotation_lattice`), up to :data:`COARSE_BITS`; the
    same bytes, fewer distinct ones. None for other tracks and with meshopt (the QUATERNION filter's bits do it)."""
    t = quantizer.track
    if t.kind != Kind.ROTATION or t.interpolation == Interpolation.CUBICSPLINE or not len(quantizer.values):
        return None
    if quantizer.meshopt or not quantizer.integers or q.storage != Storage.INT16_NORM or q.filter != "NONE":
        return None
    return quantizer._option(("coarse", q.bits + 1)) if q.bits < COARSE_BITS else None


def key_bytes(q: Quantized) -> float:
    """Rough stored bytes of one key of ``q`` (the refinement's order, not a size anyone reports): 4 per FLOAT
    component less its zeroed mantissa bits, 2 per SHORT, 1 per BYTE component; the QUATERNION filter's three
    components at its bits; the EXPONENTIAL filter's mantissa bits per component."""
    components = q.raw.shape[-1] * q.raw.shape[-2]
    if q.filter == "QUATERNION":
        return 3 * q.bits / 8
    if q.filter == "EXPONENTIAL":
        return components * (q.bits + 1) / 8
    if q.storage == Storage.FLOAT32:
        return components * (32 - q.bits) / 8
    return components * (8 * np.dtype(NORM_DTYPE[q.storage]).itemsize - q.bits) / 8


REFINE_TIMES = 2048
"""Most probe times a plan is screened at before it is measured at all times (:func:`screening_meter`), and a
refinement step is tried at unless :func:`refine_at_all_times` (``--meshopt``)."""
FULL_REFINE_WORK = 1 << 23
"""Most probe times x points of the bound's point set (1 for a clip bounded on its joints and virtual points) at
which a ``--meshopt`` refinement step is tried at every probe time (:func:`kfusd.io.web_plan.plan_web`): with the
compiled meter a trial there costs little, and steps screened at a subset broke the budget at all times and were
undone, the budget left unspent (noisy 20k x 27 glb --meshopt 1,842,753 -> 1,734,505 B; cmu_01_03 with its
162-vertex mesh 362,845 -> 352,103 B, plan 1.5 -> 1.9 s CPU). A larger product (a 3,273-vertex mesh at 40k times)
is screened, and so is the default output's refinement (noisy 20k glb: the same bytes, 21 s CPU screened, 25 s
at all times)."""


def refine_at_all_times(meter: ThreeMeter) -> bool:
    """Whether ``meter``'s probe times x points are within :data:`FULL_REFINE_WORK`."""
    points = 0 if meter.points is None else sum(len(x) for x in meter.points.local)
    return len(meter.times) * max(1, points) <= FULL_REFINE_WORK


def screening_meter(meter: ThreeMeter) -> ThreeMeter:
    """A meter of ``meter``'s clip at every k-th of its times, at most :data:`REFINE_TIMES` of them (``meter``
    itself when it has no more): a subset of the times, so its deviation is never more than ``meter``'s, and a
    plan it finds over the budget is over it at all times too."""
    if len(meter.times) <= REFINE_TIMES:
        return meter
    k = -(-len(meter.times) // REFINE_TIMES)
    return ThreeMeter(meter.clip, meter.times[::k], meter.vd * meter.mpu, points=meter.points)


def _largest_fit(fits: Callable[[int], bool], hi: int, lo: int = 0) -> int:
    """The largest k in lo..hi-1 with ``fits(k)`` when ``fits(lo)`` holds and ``fits(hi)`` does not: tried from
    the top down in doubling steps (hi-1, hi-2, hi-4, ...), then halved between the last failure and the first
    fit, so a few failures at the top cost a few trials and many cost their logarithm. Where ``fits`` holds up to
    some k and not above, this is that k (what undoing one at a time from the top finds)."""
    step, bad = 1, hi
    k = hi - 1
    while k > lo and not fits(k):
        bad, step = k, step * 2
        k = max(lo, hi - step)
    good = k
    while bad - good > 1:
        mid = (good + bad) // 2
        if fits(mid):
            good = mid
        else:
            bad = mid
    return good


def refine(
    quantizers: dict[str, TrackQuantizer],
    plan: dict[str, Quantized],
    meter: ThreeMeter,
    budget_m: float,
    weight_budget: float,
    key_times: dict[str, np.ndarray] | None = None,
    screen: ThreeMeter | None = None,
    step: Callable[[TrackQuantizer, Quantized], Quantized | None] = cheaper,
) -> tuple[dict[str, Quantized], Deviation]:
    """``plan`` (track id -> storage within the budget) made cheaper one step at a time (:func:`cheaper`) as long
    as ``meter`` measures three.js's playback within ``budget_m`` metres (what the bound covers, and the joint
    origins too: a joint no vertex follows is still a node a viewer plays) and ``weight_budget``; the result is
    held to the budget as a spec reader plays it too (:func:`played_and_read`). In rounds: each
    round tries one step per track, the steps saving most bytes first (keys x :func:`key_bytes` saved; ties: the
    plan's order); a track whose step broke the budget is not stepped again (deviation only grows as others
    step). The equal shares of :func:`channel_tolerances` leave budget unused where channels' errors do not add
    up; this spends it where it saves most. The steps are tried on ``screen`` (default :func:`screening_meter` of
    ``meter``: with more than :data:`REFINE_TIMES` probe times, every k-th of them); ``step``: the next storage of
    a track (default :func:`cheaper`; :func:`coarser` for the gzip pass);
    then the result is measured at all times and the steps taken are undone, last first, to the most that keep it
    within the budget as three.js plays it, then as both play it (searched in halving steps: :func:`_largest_fit`).
    Returns the refined plan (the plan's key times kept) and its deviation as ``meter`` measures it."""

    def within(dev: Deviation) -> bool:
        return dev.position_m <= budget_m and dev.joint_m <= budget_m and dev.weights <= weight_budget

    plan = dict(plan)
    played = {i: q.played[:, 0] for i, q in plan.items()}
    trial_meter = screening_meter(meter) if screen is None else screen
    trial_meter.deviation(played, key_times)  # it holds this plan: the steps below recompose only what moved
    taken: list[tuple[str, Quantized, Quantized]] = []  # (track id, storage before, after), in the order taken
    open_ids = [i for i in plan if i in quantizers]
    while open_ids:
        steps = [(i, step(quantizers[i], plan[i])) for i in open_ids]
        steps = [(i, q) for i, q in steps if q is not None]
        steps.sort(key=lambda s: -len(plan[s[0]].raw) * (key_bytes(plan[s[0]]) - key_bytes(s[1])))
        still = []
        for i, next_q in steps:
            played[i] = next_q.played[:, 0]
            if within(trial_meter.deviation(played, key_times)):
                after = dataclasses.replace(next_q, times=plan[i].times, time_rows=plan[i].time_rows)
                taken.append((i, plan[i], after))
                plan[i] = after
                still.append(i)
            else:
                played[i] = plan[i].played[:, 0]
        open_ids = still
    if not taken:
        return plan, played_and_read(meter, played, key_times)
    kept = [len(taken)]  # how many of the steps taken the plan holds

    def hold(k: int) -> None:
        while kept[0] > k:
            kept[0] -= 1
            i, before, _ = taken[kept[0]]
            plan[i], played[i] = before, before.played[:, 0]
        while kept[0] < k:
            i, _, after = taken[kept[0]]
            plan[i], played[i] = after, after.played[:, 0]
            kept[0] += 1

    def fits_three(k: int) -> bool:
        hold(k)
        return within(meter.deviation(played, key_times))  # incremental: only the joints the steps moved

    both: dict[int, Deviation] = {}

    def fits_both(k: int) -> bool:
        hold(k)
        both[k] = played_and_read(meter, played, key_times)
        return within(both[k])

    n = len(taken)
    if not fits_three(n):
        n = _largest_fit(fits_three, n)
    if not fits_both(n):  # the steps were tried as three.js plays them: now both
        n = _largest_fit(fits_both, n)
    hold(n)
    return plan, both[n] if n in both else played_and_read(meter, played, key_times)
