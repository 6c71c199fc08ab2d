"""Controller file formats (placeholder for the lead's registry on main).

Only the registry's entry type lives here on this branch, with the exact signature
the registry uses; ``engine.formats.polar`` builds its ``FORMAT`` from it.  The
lead's ``engine/formats/__init__.py`` (the registry, ``read_controller``) replaces
this file when the branches merge.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Callable

__all__ = ["ControllerFormat"]


@dataclass(frozen=True)
class ControllerFormat:
    """One controller file format: its name, file extensions, reader, writer and a sniffer of its first bytes."""

    name: str
    extensions: tuple[str, ...]
    read: Callable[[Path], object] | None
    write: Callable[[object, Path], None] | None
    sniff: Callable[[bytes], bool] | None
