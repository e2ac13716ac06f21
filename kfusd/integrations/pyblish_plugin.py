"""Pyblish plugins: validate animation against the studio's kfusd policy, and thin it on publish.

Install with the extra: ``pip install "kfusd[pyblish]"`` (pyblish-base). Register in a host's startup::

    from kfusd.integrations import pyblish_plugin
    pyblish_plugin.register()        # or pyblish.api.register_plugin_path(pyblish_plugin.PLUGIN_DIR)

The plugins act on instances whose family is in ``families`` (default ``["animation"]``; subclass to change it).
A collector of your own fills the instance data they read:

==================  =========================================================================================
instance.data key   meaning
==================  =========================================================================================
``path``            the animation file (USD, glTF or BVH); required
``kfusdThin``       True (default): the extractor thins the file on publish; False: the file is published as it
                    is, and the validator enforces ``kfusd check``'s policy on it
``kfusdOptions``    settings over the studio config (keys of :data:`kfusd.integrations.OPTION_KEYS` and
                    ``max_savings``); ``context.data["kfusdOptions"]`` sets them for every instance
``kfusdSource``     with ``kfusdThin`` False: the dense source of an already thinned file; the validator then
                    checks the file's error against it (``kfusd check --against``)
``stagingDir``      where the extractor writes (created if missing; default: a new temporary folder, recorded here)
==================  =========================================================================================

Settings come from the config file found upward from ``path`` (``kfusd.toml`` / ``[tool.kfusd]``), then the
context's ``kfusdOptions``, then the instance's. The extractor records ``kfusdOutput`` (the thinned file),
``kfusdReport`` (the JSON report as a dict) and appends a representation ``{"name", "ext", "files",
"stagingDir"}`` to ``representations``; integrators publish from there.
"""

from __future__ import annotations

import tempfile
from pathlib import Path
from typing import Any

try:
    import pyblish.api
except ImportError as e:  # pragma: no cover - depends on the environment
    raise ImportError('kfusd\'s Pyblish plugins need pyblish-base: pip install "kfusd[pyblish]"') from e

from kfusd.errors import CheckFailed, InputError
from kfusd.integrations import PipelineSettings, resolve_settings

PLUGIN_DIR = str(Path(__file__).resolve().parent)
"""For ``pyblish.api.register_plugin_path``; discovery there finds the plugins of this module."""


def _source_path(instance: Any) -> Path:
    path = instance.data.get("path")
    if not path:
        raise InputError(None, f"instance {instance.name!r} has no 'path' to an animation file")
    return Path(path)


def _settings(instance: Any, path: Path) -> PipelineSettings:
    overrides = {**(instance.context.data.get("kfusdOptions") or {}), **(instance.data.get("kfusdOptions") or {})}
    return resolve_settings(path, overrides)


class ValidateKfusdPolicy(pyblish.api.InstancePlugin):
    """Fail the publish when an animation breaks the studio's kfusd policy.

    Instances thinned on publish (``kfusdThin`` True) must be readable animation files. Instances published as
    they are must pass ``kfusd check``: they may not be able to shed more than ``max_savings`` of their keys at
    the tolerance, and with ``kfusdSource`` their error against it must be within ``max_error``.
    """

    order = pyblish.api.ValidatorOrder
    label = "kfusd: animation policy"
    families = ["animation"]
    hosts = ["*"]

    def process(self, instance: Any) -> None:
        from kfusd.api import check_asset
        from kfusd.io import open_document

        path = _source_path(instance)
        settings = _settings(instance, path)
        if instance.data.get("kfusdThin", True):
            doc = open_document(path, bvh_units=settings.options.get("units", "auto"))
            keys = sum(c.keys for c in doc.animations.clips)
            self.log.info("%s: %d keys in %d animation(s), thinned on publish", path, keys, len(doc.animations.clips))
            return
        outcome = check_asset(
            path, against=instance.data.get("kfusdSource"), max_savings=settings.max_savings, **settings.options
        )
        instance.data["kfusdCheck"] = outcome.to_dict()
        if not outcome.passed:
            raise CheckFailed(path, outcome.reason)
        self.log.info("%s: %s", path, outcome.reason)


class ExtractKfusdThinned(pyblish.api.InstancePlugin):
    """Thin the instance's animation into the staging folder with :func:`kfusd.compress`, then verify the written
    file against its source (``kfusd check --against``), failing if it is over the error budget."""

    order = pyblish.api.ExtractorOrder
    label = "kfusd: thin animation keys"
    families = ["animation"]
    hosts = ["*"]

    def process(self, instance: Any) -> None:
        from kfusd.api import check_asset, compress
        from kfusd.io import open_document

        if not instance.data.get("kfusdThin", True):
            self.log.info("%s: published as it is (kfusdThin is False)", instance.name)
            return
        path = _source_path(instance)
        settings = _settings(instance, path)
        staging = instance.data.get("stagingDir") or tempfile.mkdtemp(prefix="kfusd-publish-")
        instance.data["stagingDir"] = staging
        Path(staging).mkdir(parents=True, exist_ok=True)
        doc = open_document(path, bvh_units=settings.options.get("units", "auto"))
        default = doc.default_output()
        if default is None:
            raise InputError(path, "BVH has no thinned form of its own: convert it to USD or glTF first")
        output = Path(staging) / default.name
        report = compress(path, output, report=output.with_name(output.stem + ".report.json"), **settings.options)
        verdict = check_asset(output, against=path, **settings.options)
        if not verdict.passed:
            raise CheckFailed(output, verdict.reason)
        instance.data["kfusdOutput"] = str(output)
        instance.data["kfusdReport"] = report.data
        ext = output.suffix.lstrip(".")
        files = [p.name for p in report.result.written]
        instance.data.setdefault("representations", []).append(
            {"name": ext, "ext": ext, "files": files[0] if len(files) == 1 else files, "stagingDir": staging}
        )
        self.log.info(
            "%s -> %s: keys %d -> %d, max error %s m",
            path,
            output,
            report.keys_before,
            report.keys_after,
            report.max_error_m,
        )


PLUGINS = (ValidateKfusdPolicy, ExtractKfusdThinned)


def register() -> None:
    """Register kfusd's plugins with Pyblish (idempotent)."""
    for plugin in PLUGINS:
        pyblish.api.register_plugin(plugin)


def deregister() -> None:
    """Undo :func:`register`."""
    for plugin in PLUGINS:
        pyblish.api.deregister_plugin(plugin)
