"""How writers store track values, and what a player decodes from them: the single definition.

Writers call :func:`encode` to get the array they put in the file; the error metric and the reducers call
:func:`stored` (= ``decode(encode(values))``) to see values exactly as a player will after the round trip.

- ``FLOAT32``: IEEE single (glTF FLOAT accessors, USD ``quatf[]``/``float3[]``/``float[]``).
- ``FLOAT16``: IEEE half (USD ``half3[]`` scales). Values beyond +-65504 become infinite, as in the file.
- Normalized integers (glTF ``normalized: true`` outputs, KHR_mesh_quantization), per the glTF 2.0 spec
  ("Animations", normalized integer outputs)::

      encode  c = round(f * 127.0)      decode  f = max(c / 127.0, -1.0)       signed byte  (INT8_NORM)
      encode  c = round(f * 255.0)      decode  f = c / 255.0                  unsigned byte (UINT8_NORM)
      encode  c = round(f * 32767.0)    decode  f = max(c / 32767.0, -1.0)     signed short (INT16_NORM)
      encode  c = round(f * 65535.0)    decode  f = c / 65535.0                unsigned short (UINT16_NORM)

  ``round`` is round-half-away-from-zero; values are clamped to [-1, 1] (signed) or [0, 1] (unsigned) first.
  Decoding is done in float64 (a float32 decoder differs by < 1e-7).

Rotations are stored as given: normalizing keys is the writer's business before it calls :func:`encode`.
"""

from __future__ import annotations

import numpy as np

from kfusd.model import Storage, Track

_NORM_SCALE = {
    Storage.INT8_NORM: (127.0, np.int8, True),
    Storage.UINT8_NORM: (255.0, np.uint8, False),
    Storage.INT16_NORM: (32767.0, np.int16, True),
    Storage.UINT16_NORM: (65535.0, np.uint16, False),
}


def component_dtype(storage: Storage) -> np.dtype:
    """The numpy dtype of one stored component."""
    storage = Storage(storage)
    if storage == Storage.FLOAT32:
        return np.dtype(np.float32)
    if storage == Storage.FLOAT16:
        return np.dtype(np.float16)
    return np.dtype(_NORM_SCALE[storage][1])


def _round_half_away(x: np.ndarray) -> np.ndarray:
    return np.sign(x) * np.floor(np.abs(x) + 0.5)


def encode(values: np.ndarray, storage: Storage) -> np.ndarray:
    """The array a writer stores for float ``values`` (any shape), dtype :func:`component_dtype`."""
    storage = Storage(storage)
    values = np.asarray(values, dtype=np.float64)
    if storage == Storage.FLOAT32:
        return values.astype(np.float32)
    if storage == Storage.FLOAT16:
        with np.errstate(over="ignore"):
            return values.astype(np.float16)
    scale, dtype, signed = _NORM_SCALE[storage]
    clamped = np.clip(values, -1.0 if signed else 0.0, 1.0)
    return _round_half_away(clamped * scale).astype(dtype)


def decode(raw: np.ndarray, storage: Storage) -> np.ndarray:
    """Float64 values a player reads from the stored array ``raw`` (inverse of :func:`encode` up to rounding)."""
    storage = Storage(storage)
    return decode_components(np.asarray(raw), storage not in (Storage.FLOAT32, Storage.FLOAT16))


def decode_components(raw: np.ndarray, normalized: bool) -> np.ndarray:
    """Float64 values of stored components of any numpy dtype, the one decoder of stored values: floats as they
    are (signalling NaNs pass, callers check finiteness), integers as their value unless ``normalized``, then
    per the glTF spec (signed: ``max(c / (2^(n-1) - 1), -1)``, unsigned: ``c / (2^n - 1)``)."""
    if not normalized or raw.dtype.kind == "f":
        with np.errstate(invalid="ignore"):
            return raw.astype(np.float64)
    info = np.iinfo(raw.dtype)
    f = raw.astype(np.float64) / info.max
    return np.maximum(f, -1.0) if info.min < 0 else f


def stored(values: np.ndarray, storage: Storage) -> np.ndarray:
    """``values`` as a player decodes them after a writer stores them with ``storage`` (float64, same shape)."""
    return decode(encode(values, storage), storage)


def resolution(storage: Storage) -> float:
    """The largest rounding error of one component near 1.0 (half a step), for messages and tolerances."""
    storage = Storage(storage)
    if storage == Storage.FLOAT32:
        return float(np.finfo(np.float32).eps) / 2.0
    if storage == Storage.FLOAT16:
        return float(np.finfo(np.float16).eps) / 2.0
    return 0.5 / _NORM_SCALE[storage][0]


def stored_track(track: Track) -> Track:
    """A copy of ``track`` whose values (and tangents) are what a player decodes after storage."""
    return track.with_keys(
        track.times.copy(),
        stored(track.values, track.storage),
        None if track.in_tangents is None else stored(track.in_tangents, track.storage),
        None if track.out_tangents is None else stored(track.out_tangents, track.storage),
    )
