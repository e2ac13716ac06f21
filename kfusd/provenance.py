"""The digest that ties kfusd's provenance to the keys it describes.

kfusd records what it spent on a clip (:attr:`kfusd.model.Clip.prior`: glTF ``animations[i].extras.kfusd``, USD
``customData["kfusd"]`` on the SkelAnimation) and a later run spends only what is left of the bound. Tools that keep
extras or customData (gltf-transform, editors) may change the keys and leave the provenance as it was; trusting
it then claims "at most X mm from the original" for a file that is metres away. So the provenance carries
``keys_sha256``: a SHA-256 over the animation as a player decodes it, computed by the writers on what they wrote,
and the readers drop a provenance whose digest does not match the keys they decoded.

What is hashed is decoded values, not bytes: re-packing that keeps every decoded value (another bufferView layout,
meshopt compression of the same values, a binary/ASCII USD round trip) keeps the provenance; any change of a key
time, a value, an interpolation or a target drops it.

- glTF (:func:`gltf_digest`): every channel kfusd reads (node target, standard path), in the canonical order
  (node, path; stable for a crafted file that animates one target twice): target node, path, interpolation, key
  times as float32, output values as the glTF decoding of the stored components (normalized integers divided as
  the spec says), as float32, all little-endian.
- USD (:func:`usd_digest`): every time-sampled channel attribute of the SkelAnimation (translations, rotations,
  scales, blendShapeWeights) in name order: name, the stage time codes as float64, the values as usd-core returns
  them (stored half or float, hashed as float64, which holds both exactly).

Pure (hashlib and numpy only): called by the glTF/USD writers and readers.
"""

from __future__ import annotations

import hashlib
from collections.abc import Iterable

import numpy as np

DIGEST_KEY = "keys_sha256"
"""Key of the digest in the provenance dict (64 lowercase hex digits)."""


def _update(h: hashlib._Hash, label: str, array: np.ndarray) -> None:
    data = np.ascontiguousarray(array)
    h.update(f"{label}:{data.dtype.str}:{data.shape}\n".encode())
    h.update(data.tobytes())


def gltf_digest(channels: Iterable[tuple[int, str, str, np.ndarray, np.ndarray]]) -> str:
    """SHA-256 (hex) of a glTF animation's channels: (target node, target path, interpolation name, key times
    in seconds, decoded output values (keys, per key, components)), in any order."""
    h = hashlib.sha256(b"kfusd gltf keys 1\n")
    for node, path, interpolation, times, values in sorted(channels, key=lambda c: (c[0], c[1])):
        h.update(f"{node} {path} {interpolation}\n".encode())
        _update(h, "t", np.asarray(times).astype("<f4"))
        _update(h, "v", np.asarray(values).astype("<f4"))
    return h.hexdigest()


def usd_digest(channels: Iterable[tuple[str, np.ndarray, np.ndarray]]) -> str:
    """SHA-256 (hex) of a SkelAnimation's time samples: (attribute name, stage time codes, values (samples,
    elements, components) as stored, i.e. already rounded to the attribute's half/float), in any order."""
    h = hashlib.sha256(b"kfusd usd keys 1\n")
    for name, codes, values in sorted(channels, key=lambda c: c[0]):
        h.update(f"{name}\n".encode())
        _update(h, "t", np.asarray(codes).astype("<f8"))
        _update(h, "v", np.asarray(values).astype("<f8"))
    return h.hexdigest()


def verified(prior: dict | None, digest: str, where: str, notes: list[str]) -> dict | None:
    """``prior`` (a checked provenance dict, or None) if it may be trusted for keys whose digest is ``digest``:
        with a matching ``keys_sha256``, or without one (written before kfusd recorded digests: kept, with a note that
        it is unverified). A mismatch: None, and a warning. ``where`` names the file, the animation and the record,
    e.g. ``"walk.glb: animation 0 (walk): extras.kfusd"``."""
    if prior is None:
        return None
    recorded = prior.get(DIGEST_KEY)
    if recorded is None:
        notes.append(
            f"{where} has no digest of the keys (written or converted by an older kfusd): trusted unverified; "
            "if another tool changed the keys since, the error reported against the original is not a bound"
        )
        return prior
    if recorded != digest:
        notes.append(
            f"{where} does not match the keys (changed by another tool since kfusd wrote it); measured as a new source"
        )
        return None
    return prior
