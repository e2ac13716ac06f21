"""Web storage (quantized keys, EXT_meshopt_compression) for a clip converted to glTF and thinned in one step.

``kfusd convert SRC OUT.glb --compress`` and ``kfusd compress SRC -o OUT.glb`` (SRC a BVH or USD file) write the
same kind of file: the glTF :mod:`kfusd.convert.to_gltf` builds, its animation stored as
:class:`kfusd.io.web_plan.WebStorage` says (``--quantize`` by default, ``--no-quantize``, ``--meshopt``), with the
storage planned before writing so that the error reported includes it (:func:`plan_converted`).
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np

from kfusd.convert.to_gltf import build_document
from kfusd.io import meshopt
from kfusd.io.gltf import GltfDocument
from kfusd.io.gltf_read import container_from_json
from kfusd.io.web_plan import WebStorage, node_rest
from kfusd.model import Clip, Kind
from kfusd.options import CompressOptions
from kfusd.reduce.clip import ClipResult, with_storage
from kfusd.reduce.objective import KEY_COUNT, KeysThenSharedTimes, Objective, objective_for

__all__ = ["converted_gltf", "objective", "plan_converted", "web_storage"]


def web_storage(options: CompressOptions, gltf_output: bool) -> WebStorage | None:
    """The storage a glTF output of a run with ``options`` gets: for the bounded method (not budget mode: it has
    no bound to quantize within) with ``quantize`` (default) or ``meshopt``; None for other outputs and
    ``--no-quantize``. UsageError when ``meshopt`` needs the missing meshopt package."""
    if not gltf_output or options.method != "bounded" or options.keep is not None:
        return None
    if not (options.quantize or options.meshopt):
        return None
    if options.meshopt:
        meshopt.require()
    return WebStorage(quantize=options.quantize, meshopt=options.meshopt)


def objective(web: WebStorage | None) -> Objective:
    """What the reduction minimizes for an output written with ``web`` storage (:func:`web_storage`): with
    ``--meshopt`` the glTF output's bytes (rotations priced as normalized SHORT, 2 bytes a component), so that
    samplers share time sets where that is smaller (:mod:`kfusd.reduce.timesets`); the quantized default: the key
    count, then shared time sets only where the data also deflates no larger
    (:class:`kfusd.reduce.objective.KeysThenSharedTimes`: the extra keys' values can gzip worse than the irregular
    times they save; samples/cmu_131_01_short.glb: gzip 28.5 -> 29.0 kB unguarded). No web storage
    (``--no-quantize``, USD): the key count (USD shares every key time of an attribute anyway)."""
    if web is None:
        return KEY_COUNT
    priced = objective_for("glb", {Kind.ROTATION: 2})
    return priced if web.meshopt else KeysThenSharedTimes(priced)


def converted_gltf(clip: Clip, dest: Path) -> GltfDocument:
    """The glTF document a conversion writes for ``clip`` (:func:`kfusd.convert.to_gltf.build_document`), open in
    memory as if read from ``dest``, so that its stored keys can be planned and saved with web storage."""
    doc, blob = build_document(clip)
    text = json.dumps(doc, ensure_ascii=False, separators=(",", ":"), allow_nan=False).encode("utf-8")
    return GltfDocument._from_container(container_from_json(dest, text, blob or None, True))


def plan_converted(
    result: ClipResult, dest: Path, web: WebStorage, converted: GltfDocument | None = None
) -> tuple[ClipResult, GltfDocument]:
    """``result`` (a reduction of a clip regrouped for glTF) as its converted glTF stores it: the converted
    document (``converted``, built from ``result.reduced`` when None) with its storage planned (``plans``, pass
    both to :meth:`GltfDocument.save`), measured as three.js plays it at the original's sample times (as the
    converter shifts them) and the converted keys' times; channels three.js plays at their node's rest value
    may be left out (:attr:`WebStorage.rest`); the result's error raised by the measured deviation
    (:func:`kfusd.reduce.clip.with_storage`)."""
    if converted is None:
        converted = converted_gltf(result.reduced, dest)
    rest = node_rest(converted._container.doc, converted.joint_nodes)
    storage = dataclasses.replace(web, virtual_distance_m=result.options.virtual_distance_m, rest=rest)
    prior = result.reduced.prior
    if result.options.max_weight_error is not None and prior is not None:
        left = result.options.max_weight_error - (prior.get("weights_error") or 0.0)
        storage = dataclasses.replace(storage, weight_budget=max(left, 0.0))
    clip = converted.animations.clips[0]
    shift = min((float(t.times[0]) for t in clip.tracks), default=0.0) - min(
        (float(t.times[0]) for t in result.reduced.tracks), default=0.0
    )
    at = np.union1d(result.original.sample_times() + shift, clip.sample_times())
    plan = converted.plan_web(clip, storage, times=at)
    converted.plans = {clip.name: plan}  # type: ignore[attr-defined]
    return with_storage(result, plan, reduced=dataclasses.replace(result.reduced, prior=plan.clip.prior)), converted
