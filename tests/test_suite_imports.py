"""Start-up cost: the converter does not import the USD reader (usd-core) for one constant. That ``import kfusd.cli``
and a glTF compress never import usd-core is checked in test_usdspeed_startup's fresh interpreter (one process for
both probes)."""

from __future__ import annotations


def test_the_converter_writes_the_provenance_key_the_usd_reader_reads() -> None:
    """kfusd.convert.to_usd keeps its own copy of the customData key (importing kfusd.io.usd_read would import
    pxr at start-up): it must be the reader's."""
    from kfusd.convert import to_usd
    from kfusd.io import usd_read

    assert to_usd.PRIOR_KEY == usd_read.PRIOR_KEY
