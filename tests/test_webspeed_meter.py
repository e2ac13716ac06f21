"""Issue 17, the three.js meter at speed: :class:`kfusd.io.three_playback.ThreeMeter` composes and measures in one
compiled pass over time (:mod:`kfusd.io.three_playback_kernels`) and holds no per-time world transforms; its
figures decide the web storage plan (a different last bit can change a plan and so the output), so they must be
bit-identical to the numpy meter it replaced, which is kept here as the reference (copied from 954e103), on
random rigs: branching, several roots, channels without tracks, two tracks on one channel, STEP and LINEAR, keys
of length 1 + e as three.js holds dequantized rotations, moved key times, tracks dropped from a call, a point set
with uneven and empty joints, morph weights with metres per weight; and across a sequence of incremental calls."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from kfusd.interpolate import evaluate
from kfusd.io import three_playback as tp
from kfusd.kinematics import local_pose, world_transforms
from kfusd.model import Clip, Interpolation, Joint, Kind, Skeleton, Track
from kfusd.points import PointSet

# ------------------------------------------------------------ the numpy meter and playback (954e103)

POINT_CHUNK = 1 << 21
SLERP_DOT = 0.9995


def old_three_slerp(q0, q1, t):
    q0 = np.asarray(q0, dtype=np.float64)
    q1 = np.asarray(q1, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64)[:, None]
    equal = np.all(q0 == q1, axis=-1, keepdims=True)
    dot = np.sum(q0 * q1, axis=-1, keepdims=True)
    q1 = np.where(dot < 0, -q1, q1)
    dot = np.abs(dot)
    s = 1.0 - t
    theta = np.arccos(np.clip(dot, -1.0, 1.0))
    sin = np.sin(theta)
    with np.errstate(divide="ignore", invalid="ignore"):
        slerp = q0 * (np.sin(s * theta) / sin) + q1 * (np.sin(t * theta) / sin)
    lerp = q0 * s + q1 * t
    lerp = lerp / np.linalg.norm(lerp, axis=-1, keepdims=True)
    return np.where(equal, q0, np.where(dot < SLERP_DOT, slerp, lerp))


def old_three_play(kind, interpolation, times, keys, t):
    times = np.asarray(times, dtype=np.float32).astype(np.float64)
    keys = np.asarray(keys, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64)
    n = len(times)
    if n == 1:
        return np.broadcast_to(keys[0], (len(t), keys.shape[1])).copy()
    i = np.searchsorted(times, t, side="right") - 1
    before, after = i < 0, i >= n - 1
    i = np.clip(i, 0, n - 2)
    alpha = (t - times[i]) / (times[i + 1] - times[i])
    if interpolation == Interpolation.STEP:
        out = keys[i].copy()
    elif kind == Kind.ROTATION:
        out = old_three_slerp(keys[i], keys[i + 1], alpha)
    else:
        out = keys[i] + (keys[i + 1] - keys[i]) * alpha[:, None]
    out[before] = keys[0]
    out[after] = keys[-1]
    return out


def _old_reference_world(clip, times):
    return world_transforms(clip.skeleton.parents, *local_pose(clip, np.asarray(times, dtype=np.float64)))


class OldMeter:
    """kfusd.io.three_playback.ThreeMeter as of 954e103 (numpy), verbatim but for names (three_play and
    three_slerp as of then too)."""

    def __init__(self, clip, times, virtual_distance_m, reference=None, points=None):
        self.clip, self.points = clip, points
        self.times = np.asarray(times, dtype=np.float64)
        self.mpu = clip.skeleton.error_meters_per_unit
        self.vd = virtual_distance_m / self.mpu
        self.parents = np.asarray(clip.skeleton.parents)
        self.reference = reference if reference is not None else _old_reference_world(clip, self.times)
        self.T0, self.R0, self.S0 = local_pose(clip, self.times)
        self.T, self.R, self.S = self.T0.copy(), self.R0.copy(), self.S0.copy()
        M, J = len(self.times), len(self.parents)
        self.L = np.empty((M, J, 3, 3))
        self.WL = np.empty((M, J, 3, 3))
        self.WT = np.empty((M, J, 3))
        self._keys = {}
        self._fresh = False
        self._worst = np.zeros((J, M))
        self._origin = np.zeros(J)
        self._want = {t.id: evaluate(t, self.times) for t in clip.tracks if t.kind == Kind.WEIGHTS}
        if points is not None:
            self._pts, self._wts = points.padded()

    def world(self, played, key_times=None):
        key_times = key_times or {}
        J = len(self.parents)
        changed = np.zeros(J, dtype=bool) if self._fresh else np.ones(J, dtype=bool)
        joint_tracks = [t for t in self.clip.tracks if t.kind != Kind.WEIGHTS and t.joint >= 0]
        for t in joint_tracks:
            now = None
            if t.id in played:
                now = (np.asarray(played[t.id]).copy(), np.asarray(key_times.get(t.id, t.times)).copy())
            was = self._keys.get(t.id)
            same = (now is None and was is None) or (
                now is not None
                and was is not None
                and now[0].shape == was[0].shape
                and now[1].shape == was[1].shape
                and np.array_equal(now[0], was[0])
                and np.array_equal(now[1], was[1])
            )
            if not same:
                self._keys[t.id] = now
                changed[t.joint] = True
        local = {Kind.TRANSLATION: (self.T, self.T0), Kind.ROTATION: (self.R, self.R0), Kind.SCALE: (self.S, self.S0)}
        for j in np.flatnonzero(changed):
            for target, base in local.values():
                target[:, j] = base[:, j]
        for t in joint_tracks:
            got = self._keys.get(t.id)
            if changed[t.joint] and got is not None:
                local[t.kind][0][:, t.joint] = old_three_play(t.kind, t.interpolation, got[1], got[0], self.times)
        dirty = changed.copy()
        WL, WT = self.WL, self.WT
        for j, p in enumerate(self.parents):
            if p >= 0 and dirty[p]:
                dirty[j] = True
            if not dirty[j]:
                continue
            self.L[:, j] = tp.three_rotation_matrix(self.R[:, j]) * self.S[:, j, None, :]
            if p < 0:
                WL[:, j], WT[:, j] = self.L[:, j], self.T[:, j]
            else:
                WL[:, j] = WL[:, p] @ self.L[:, j]
                WT[:, j] = np.einsum("mab,mb->ma", WL[:, p], self.T[:, j]) + WT[:, p]
        self._fresh = True
        return dirty

    def deviation(self, played, key_times=None):
        key_times = key_times or {}
        mpu, times = self.mpu, self.times
        dirty = self.world(played, key_times)
        WL0, WT0 = self.reference
        for j in np.flatnonzero(dirty):
            dp = self.WT[:, j] - WT0[:, j]
            dL = self.WL[:, j] - WL0[:, j]
            origins = np.linalg.norm(dp, axis=-1)
            self._origin[j] = float(origins.max(initial=0.0))
            if self.points is None:
                worst = origins
                for axis in range(3):
                    worst = np.maximum(worst, np.linalg.norm(dp + self.vd * dL[..., :, axis], axis=-1))
                self._worst[j] = worst
            else:
                pts, wts = self._pts[j], self._wts[j]
                step = max(1, POINT_CHUNK // max(1, pts.shape[0]))
                for i in range(0, len(times), step):
                    d = np.einsum("mab,pb->mpa", dL[i : i + step], pts) + dp[i : i + step, None, :]
                    self._worst[j, i : i + step] = (np.linalg.norm(d, axis=-1) * wts[None]).max(axis=1, initial=0.0)
        joint = float(self._origin.max(initial=0.0)) * mpu
        morph = np.zeros(len(times))
        weights = 0.0
        points = self.points
        for t in self.clip.tracks:
            if t.kind == Kind.WEIGHTS and t.id in played:
                got = old_three_play(t.kind, t.interpolation, key_times.get(t.id, t.times), played[t.id], times)
                dw = np.abs(got - self._want[t.id])
                weights = max(weights, float(dw.max(initial=0.0)))
                if points is not None and t.id in points.morph_scale_m:
                    morph += dw @ np.asarray(points.morph_scale_m[t.id], dtype=np.float64)
        per_time = self._worst.max(axis=0, initial=0.0)
        if points is None:
            position = float(per_time.max(initial=0.0)) * mpu
        else:
            position = float((per_time * mpu + morph).max(initial=0.0))
        return tp.Deviation(position, joint, weights)


# ------------------------------------------------------------------------------------------- random rigs


def random_rig(seed: int, joints: int = 11, keys: int = 23) -> Clip:
    """Branching joints with two roots, uneven key times, rest poses with turned and scaled joints (centimetres:
    metres per unit 0.01); per joint a random subset of T, R, S tracks (one joint with two rotation tracks), a
    STEP track, and a weights track."""
    rng = np.random.default_rng(seed)
    parents = [-1] + [int(rng.integers(-1, i)) if i == 4 else int(rng.integers(0, i)) for i in range(1, joints)]
    rest = []
    for i, p in enumerate(parents):
        r = rng.normal(size=4)
        rest.append(Joint(f"j{i}", p, rng.normal(size=3) * 10, r / np.linalg.norm(r), rng.uniform(0.8, 1.3, size=3)))
    skeleton = Skeleton(rest, meters_per_unit=0.01)
    times = np.cumsum(rng.uniform(0.02, 0.06, size=keys))
    tracks = []
    for j in range(joints):
        for kind in (Kind.TRANSLATION, Kind.ROTATION, Kind.SCALE):
            if rng.random() < 0.25 and j != 0:
                continue  # the rest value plays
            if kind == Kind.ROTATION:
                v = rng.normal(size=4) + 0.2 * rng.normal(size=(keys, 4)).cumsum(0)
                v /= np.linalg.norm(v, axis=1, keepdims=True)
            elif kind == Kind.TRANSLATION:
                v = rng.normal(size=3) * 10 + rng.normal(size=(keys, 3)).cumsum(0)
            else:
                v = 1.0 + 0.05 * rng.normal(size=(keys, 3))
            step = Interpolation.STEP if rng.random() < 0.15 else Interpolation.LINEAR
            tracks.append(Track(f"j{j}.{kind.value}", j, kind, times, v, step))
    twice = [t for t in tracks if t.kind == Kind.ROTATION and t.joint > 0][0]
    tracks.append(replace(twice, id=twice.id + ".again", values=twice.values[::-1].copy()))
    tracks.append(Track("w", -1, Kind.WEIGHTS, times, rng.uniform(0, 1, size=(keys, 2))))
    return Clip(f"rig{seed}", skeleton, tracks)


def as_played(clip: Clip, rng: np.random.Generator, scale: float = 1.0) -> dict[str, np.ndarray]:
    """Keys as three.js holds stored ones: rotations a little off unit length and direction, translations,
    scales and weights a little off, about ``scale`` x 1e-3 of their size."""
    out = {}
    for t in clip.tracks:
        out[t.id] = t.values + scale * 1e-3 * rng.normal(size=t.values.shape) * np.abs(t.values).max()
    return out


def rig_points(clip: Clip, rng: np.random.Generator) -> PointSet:
    """Uneven points per joint (none on some), weights in (0, 1], a morph scale for the weights track."""
    J = len(clip.skeleton.joints)
    counts = [int(rng.integers(0, 12)) if j % 3 else 0 for j in range(J)]
    counts[1] = 20
    local = [rng.normal(size=(n, 3)) * 20 for n in counts]
    weight = [rng.uniform(0.1, 1.0, size=n) for n in counts]
    return PointSet(local, weight, morph_scale_m={"w": np.array([0.003, 0.01])}, label="mesh")


def probe(clip: Clip) -> np.ndarray:
    t = np.unique(np.concatenate([t.times for t in clip.tracks]))
    return np.sort(np.r_[t, (t[1:] + t[:-1]) / 2, t[0] - 0.01, t[-1] + 0.02])


def calls(clip: Clip, seed: int) -> list[tuple[dict, dict]]:
    """A sequence of (played, key_times) a storage plan makes: all tracks, one track changed, a track dropped
    (its channel plays kfusd's keys again), moved key times, the same call twice, the keys normalized (a spec
    reader), a channel's second track dropped, everything again."""
    rng = np.random.default_rng(seed)
    played = as_played(clip, rng)
    joint_ids = [t.id for t in clip.tracks if t.kind != Kind.WEIGHTS]
    out = [(dict(played), {})]
    one = dict(played)
    one[joint_ids[3]] = played[joint_ids[3]] * (1 + 1e-4)
    out.append((dict(one), {}))
    dropped = dict(one)
    del dropped[joint_ids[5]]
    out.append((dict(dropped), {}))
    moved = {t.id: (t.times + 1e-4 * rng.normal(size=len(t.times))).astype(np.float32) for t in clip.tracks[::2]}
    moved = {i: np.sort(v) for i, v in moved.items()}
    out.append((dict(dropped), moved))
    out.append((dict(dropped), moved))
    out.append((tp.read_keys(clip, dropped), moved))
    again = [t.id for t in clip.tracks if t.id.endswith(".again")][0]
    no_again = dict(dropped)
    del no_again[again]
    out.append((no_again, {}))
    out.append((as_played(clip, rng, 3.0), {}))
    return out


def _blas_fuses() -> bool:
    """Whether numpy's 3x3 matrix products on this machine are the fused multiply-add chain
    ``fma(a2, b2, fma(a1, b1, a0 * b0))`` (checked on random stacks, through exact rational arithmetic)."""
    from fractions import Fraction

    rng = np.random.default_rng(7)
    a, b = rng.normal(size=(64, 3, 3)), rng.normal(size=(64, 3, 3))
    got = a @ b
    for k in range(8):
        for i in range(3):
            for j in range(3):
                acc = float(Fraction(a[k, i, 0]) * Fraction(b[k, 0, j]))
                for m in (1, 2):
                    acc = float(Fraction(a[k, i, m]) * Fraction(b[k, m, j]) + Fraction(acc))
                if acc != got[k, i, j]:
                    return False
    return True


BLAS_FUSES = _blas_fuses()


def close(got: np.ndarray, want: np.ndarray) -> None:
    """Bit-equal where numpy's products are the kernel's (:func:`_blas_fuses`), else within 1e-12 relative."""
    if BLAS_FUSES:
        np.testing.assert_array_equal(got, want)
    else:
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-300)


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
@pytest.mark.parametrize("with_points", [False, True], ids=["joints", "points"])
def test_meter_figures_are_the_numpy_meters(seed: int, with_points: bool) -> None:
    """Every call's position, joint and weights deviation equals the numpy meter's, call after call of one
    incremental meter, and a fresh meter's to the last bit. Against the numpy meter: to the last bit where numpy's
    3x3 products are the fused multiply-add chain the kernel computes (OpenBLAS's Haswell dgemm, this team's
    machines), within 1e-12 relative elsewhere (another BLAS sums in another order; the kernel does not depend on
    it, so kfusd's outputs stay the same there)."""
    clip = random_rig(seed)
    times = probe(clip)
    points = rig_points(clip, np.random.default_rng(seed + 100)) if with_points else None
    old, new = OldMeter(clip, times, 0.1, points=points), tp.ThreeMeter(clip, times, 0.1, points=points)
    seen = set()
    for played, key_times in calls(clip, seed):
        want = old.deviation(played, key_times)
        got = new.deviation(played, key_times)
        close(
            np.array([got.position_m, got.joint_m, got.weights]),
            np.array([want.position_m, want.joint_m, want.weights]),
        )
        fresh = tp.ThreeMeter(clip, times, 0.1, points=points).deviation(played, key_times)
        assert fresh == got
        seen.add(got.position_m)
    assert len(seen) >= 4  # the calls measure different things


@pytest.mark.parametrize("seed", [4, 5])
def test_three_world_is_the_numpy_meters(seed: int) -> None:
    """three_world (every joint composed, the world transforms written out) equals the numpy meter's WL, WT."""
    clip = random_rig(seed, joints=9)
    times = probe(clip)
    for played, key_times in calls(clip, seed)[:4]:
        old = OldMeter(clip, times, 0.0, reference=(np.empty(0), np.empty(0)))
        old.world(played, key_times)
        WL, WT = tp.three_world(clip, played, times, key_times)
        close(WL, old.WL)
        close(WT, old.WT)


def test_reference_in_chunks_is_one_pass(monkeypatch: pytest.MonkeyPatch) -> None:
    """The float clip's world transforms computed a few times at a time equal one whole pass."""
    clip = random_rig(6)
    times = probe(clip)
    WL, WT = _old_reference_world(clip, times)
    monkeypatch.setattr(tp, "REFERENCE_CHUNK", 7)
    WLc, WTc = tp.reference_world(clip, times)
    np.testing.assert_array_equal(WLc, WL)
    np.testing.assert_array_equal(WTc, WT)


def test_meter_holds_no_world_transforms_per_time() -> None:
    """What a meter keeps between calls: the float clip's world transforms and the played local channels (12 + 10
    floats per time and joint), per joint maxima (no per-time worst without morph scales), the keys; the numpy
    meter held 49 floats per time and joint."""
    clip = random_rig(7, keys=200)
    times = probe(clip)
    meter = tp.ThreeMeter(clip, times, 0.1)
    meter.deviation(as_played(clip, np.random.default_rng(7)))
    arrays = [a for a in vars(meter).values() if isinstance(a, np.ndarray)]
    arrays += [a for v in vars(meter).values() if isinstance(v, tuple) for a in v if isinstance(a, np.ndarray)]
    per = sum(a.nbytes for a in arrays) / (len(times) * len(clip.skeleton.joints) * 8)
    assert per <= 22.5, per
    assert meter._worst.shape == (len(clip.skeleton.joints), 1)


def test_three_play_is_the_numpy_playback() -> None:
    """three_play (compiled lerp and slerpFlat, numpy's sines on the true-slerp rows only) equals the numpy
    playback to the bit: rotations with identical keys, negative dots, dots on both sides of 0.9995, keys of
    length 1 + e, probe times before the first key, between, on and after the last; translations, weights, STEP,
    one key; and three_slerp on its own."""
    rng = np.random.default_rng(11)
    n = 400
    times = np.cumsum(rng.uniform(0.001, 0.05, size=n))
    q = rng.normal(size=(n, 4))
    steps = rng.choice([1e-4, 1e-2, 0.3, 2.0], size=(n, 1)) * rng.normal(size=(n, 4))
    q = np.cumsum(steps, axis=0) + rng.normal(size=4)
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q *= 1 + 1e-4 * rng.normal(size=(n, 1))
    q[rng.random(n) < 0.3] *= -1  # negative dots
    q[10:14] = q[10]  # identical keys
    t = np.sort(np.r_[rng.uniform(times[0] - 0.1, times[-1] + 0.1, size=3000), times, times[:1] - 1, times[-1:] + 1])
    for kind, keys in ((Kind.ROTATION, q), (Kind.TRANSLATION, q[:, :3] * 7), (Kind.WEIGHTS, q[:, :2])):
        for interp in (Interpolation.LINEAR, Interpolation.STEP):
            got = tp.three_play(kind, interp, times, keys, t)
            np.testing.assert_array_equal(got, old_three_play(kind, interp, times, keys, t))
        np.testing.assert_array_equal(
            tp.three_play(kind, Interpolation.LINEAR, times[:1], keys[:1], t),
            old_three_play(kind, Interpolation.LINEAR, times[:1], keys[:1], t),
        )
    a, b = q[rng.integers(0, n, 5000)], q[rng.integers(0, n, 5000)]
    b[:100] = a[:100]
    alpha = rng.uniform(0, 1, size=5000)
    np.testing.assert_array_equal(tp.three_slerp(a, b, alpha), old_three_slerp(a, b, alpha))
    dot = np.abs(np.sum(a * b, axis=1))
    assert (dot < SLERP_DOT).sum() > 100 and (dot >= SLERP_DOT).sum() > 100
