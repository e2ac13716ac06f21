"""Example publish hook: thin animation keys when an artist publishes, ShotGrid Toolkit / AYON style.

Copy this file into your pipeline configuration and adapt it. It runs as it is in three ways:

- **ShotGrid Toolkit** (tk-multi-publish2): add it to the publish plugins of your environment, e.g.
  ``publish_plugins: ["{self}/publish_file.py", "{config}/kfusd_publish_hook.py"]``. Toolkit gives the class its
  base (``sgtk.get_hook_baseclass()``), ``self.logger``, ``settings`` (name -> object with ``.value``) and
  ``item`` (``item.properties["path"]`` is the file collected). The hook thins the file into
  ``item.properties["publish_path"]`` (default: ``<stem>.kf.<ext>`` beside the source) before the publish plugin
  that registers it runs, and leaves ``item.properties["kfusd_report"]`` for later plugins.
- **AYON / OpenPype**: these pipelines use Pyblish; use :mod:`kfusd.integrations.pyblish_plugin`, or call
  :func:`thin_for_publish` from an extractor of your own.
- **Anything else** (a farm job, a custom publisher): call :func:`thin_for_publish`, or drive the hook with a
  :class:`PublishItem`.

Settings (all optional; empty values fall back to the studio config file found upward from the source, then to
kfusd's defaults): ``kfusd max error`` ("1mm"), ``kfusd keep`` (share of keys), ``kfusd method``, and ``kfusd
max savings`` -- the check policy for files published as they are, which ``kfusd thin`` False selects.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from kfusd.errors import InputError, KfusdError
from kfusd.integrations import resolve_settings
from kfusd.io import SUPPORTED_SUFFIXES

try:  # inside ShotGrid Toolkit the hook derives from the configured base class
    import sgtk  # type: ignore[import-not-found]

    HookBaseClass = sgtk.get_hook_baseclass()
except ImportError:  # anywhere else: a plain class
    HookBaseClass = object

SETTING_KEYS = {
    "kfusd max error": "max_error",
    "kfusd keep": "keep",
    "kfusd method": "method",
    "kfusd max savings": "max_savings",
}
"""Hook setting names -> kfusd settings (:data:`kfusd.integrations.OPTION_KEYS` and ``max_savings``)."""


@dataclass
class PublishItem:
    """The part of a tk-multi-publish2 item this hook reads and writes, to drive it outside Toolkit."""

    name: str
    properties: dict[str, Any] = field(default_factory=dict)


def thin_for_publish(source: str | Path, publish_path: str | Path | None = None, **settings: Any) -> Any:
    """Thin ``source`` into ``publish_path`` (default ``<stem>.kf.<ext>`` beside it) and write the report beside
    the output; returns the :class:`kfusd.Report`. ``settings`` override the studio config found upward from
    ``source`` (keys of :data:`kfusd.integrations.OPTION_KEYS`). Raises KfusdError on bad input or settings."""
    from kfusd.api import compress

    resolved = resolve_settings(source, settings)
    return compress(source, publish_path, **resolved.options)


def _values(settings: Mapping[str, Any] | None) -> dict[str, Any]:
    """Hook settings (Toolkit setting objects or plain values) as kfusd settings; empty values dropped."""
    out: dict[str, Any] = {}
    for name, value in (settings or {}).items():
        value = getattr(value, "value", value)
        if name in SETTING_KEYS and value not in (None, ""):
            out[SETTING_KEYS[name]] = value
    return out


class KfusdPublishPlugin(HookBaseClass):
    """A tk-multi-publish2 publish plugin that thins USD and glTF animation keys before the file is registered."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        if not hasattr(self, "logger"):  # Toolkit provides one
            self.logger = logging.getLogger("kfusd.publish")

    @property
    def name(self) -> str:
        return "Thin animation keys (kfusd)"

    @property
    def description(self) -> str:
        return "Keeps the fewest animation keys within the studio's world-space error budget (kfusd)."

    @property
    def settings(self) -> dict[str, dict[str, Any]]:
        return {
            "kfusd max error": {"type": "str", "default": "", "description": "e.g. 1mm (empty: studio config)"},
            "kfusd keep": {"type": "float", "default": None, "description": "keep this share of keys instead"},
            "kfusd method": {"type": "str", "default": "", "description": "bounded (default) or paper"},
            "kfusd max savings": {"type": "float", "default": None, "description": "check policy, share of keys"},
            "kfusd thin": {"type": "bool", "default": True, "description": "False: publish as is, only check"},
        }

    @property
    def item_filters(self) -> list[str]:
        return ["file.usd", "file.gltf", "file.animation"]

    def accept(self, settings: Mapping[str, Any], item: Any) -> dict[str, bool]:
        """Accept USD and glTF files (BVH needs converting first)."""
        path = Path(str(item.properties.get("path", "")))
        ok = path.suffix.lower() in SUPPORTED_SUFFIXES and path.suffix.lower() != ".bvh"
        return {"accepted": ok, "checked": ok}

    def validate(self, settings: Mapping[str, Any], item: Any) -> bool:
        """Thinning on publish: the file must read. Publishing as is: it must pass ``kfusd check``."""
        from kfusd.api import check_asset
        from kfusd.io import open_document

        path = Path(str(item.properties["path"]))
        try:
            resolved = resolve_settings(path, _values(settings))
            if self._thin(settings):
                open_document(path)
                return True
            outcome = check_asset(path, max_savings=resolved.max_savings, **resolved.options)
        except KfusdError as e:
            self.logger.error("kfusd: %s", e.one_line())
            return False
        item.properties["kfusd_check"] = outcome.to_dict()
        if not outcome.passed:
            self.logger.error("kfusd: %s: %s", path, outcome.reason)
        return outcome.passed

    def publish(self, settings: Mapping[str, Any], item: Any) -> None:
        """Write the thinned file to ``item.properties["publish_path"]`` (set it there when absent)."""
        if not self._thin(settings):
            return
        source = Path(str(item.properties["path"]))
        target = item.properties.get("publish_path")
        report = thin_for_publish(source, target, **_values(settings))
        if report.output is None:
            raise InputError(source, "nothing was written")
        item.properties["publish_path"] = str(report.output)
        item.properties["kfusd_report"] = report.data
        self.logger.info("kfusd: %s -> %s: keys %d -> %d", source, report.output, report.keys_before, report.keys_after)

    def finalize(self, settings: Mapping[str, Any], item: Any) -> None:
        report = item.properties.get("kfusd_report")
        if report:
            saved = report["input"]["bytes"] - (report["output"] or {}).get("bytes", 0)
            self.logger.info("kfusd: %s saved %d bytes", item.name, saved)

    @staticmethod
    def _thin(settings: Mapping[str, Any] | None) -> bool:
        value = (settings or {}).get("kfusd thin", True)
        return bool(getattr(value, "value", value))
