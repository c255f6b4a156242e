"""The bridge's DBC (``drivers/data/adis16354_bridge.dbc``, linked from ``config/``)."""

from __future__ import annotations

from importlib import resources
from pathlib import Path

DBC_NAME = "adis16354_bridge.dbc"


def dbc_path() -> Path:
    """The packaged copy (identical to config/'s; a test checks)."""
    return Path(str(resources.files("drivers") / "data" / DBC_NAME))


def load_dbc(path: str | Path | None = None):
    """A cantools database of the bridge layout."""
    import cantools

    return cantools.database.load_file(str(path or dbc_path()))
