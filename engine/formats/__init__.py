"""Controller files in the field's formats, behind one registry.

A :class:`ControllerFormat` names a format, the file extensions it owns, a reader
and/or a writer, and optionally a ``sniff`` test on the first bytes of a file (for
files whose name says nothing, like the ReachNN networks).  :func:`read_controller`
picks the format by extension, else by sniffing, else tries JSON;
:func:`write_controller` picks it by extension.  A new format is one module that
defines ``FORMAT`` and one entry in :data:`_MODULES`.

The JSON format is the project's own controller object (:func:`engine.controllers.
controller_from_json`); a ``vitl learn --out`` result file is read as its
``"controller"`` entry.
"""

from __future__ import annotations

import importlib
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from ..controllers import Controller, ControllerError, controller_from_json

__all__ = ["ControllerFormat", "FORMATS", "register_format", "format_named", "read_controller", "write_controller"]


@dataclass(frozen=True)
class ControllerFormat:
    """One controller file format: ``read(path)`` and/or ``write(controller, path)``."""

    name: str
    extensions: tuple[str, ...]
    read: Callable[[Path], Controller] | None = None
    write: Callable[[Controller, Path], None] | None = None
    sniff: Callable[[bytes], bool] | None = None


FORMATS: dict[str, ControllerFormat] = {}
"""Format name -> format, in registration order."""


def register_format(fmt: ControllerFormat) -> ControllerFormat:
    FORMATS[fmt.name] = fmt
    return fmt


def _read_json(path: Path) -> Controller:
    try:
        obj = json.loads(path.read_text())
    except UnicodeDecodeError as exc:
        raise ControllerError(f"controller file {path} is not text (JSON)") from exc
    except json.JSONDecodeError as exc:
        raise ControllerError(f"controller file {path} is not valid JSON: {exc.msg} (line {exc.lineno})") from exc
    except RecursionError as exc:
        raise ControllerError(f"controller file {path} is nested too deeply to read") from exc
    if isinstance(obj, dict) and "controller" in obj and "type" not in obj:
        obj = obj["controller"]  # a `vitl learn --out` result
    return controller_from_json(obj)


INDENT_LIMIT = 1_000_000
"""Characters up to which a JSON controller file is indented: json's indenting encoder is pure Python,
~10x slower than its C one (a 2-5000-5000-1 network took 168 s to write, one number per line)."""


def _write_json(controller: Controller, path: Path) -> None:
    doc = controller.to_json()
    text = json.dumps(doc)
    if len(text) <= INDENT_LIMIT:
        text = json.dumps(doc, indent=1)
    path.write_text(text + "\n")


register_format(
    ControllerFormat("json", (".json",), _read_json, _write_json, sniff=lambda head: head.lstrip()[:1] in (b"{", b"["))
)

_MODULES = ("engine.formats.polar", "engine.formats.onnx", "engine.formats.nnet")
"""Modules defining one ``FORMAT`` each (a new format is one more entry)."""

for _name in _MODULES:
    register_format(importlib.import_module(_name).FORMAT)


def format_named(name: str) -> ControllerFormat:
    """The format called ``name`` (``json``, ``polar``, ...)."""
    if name not in FORMATS:
        raise ControllerError(f"unknown controller format {name!r} (known: {', '.join(FORMATS)})")
    return FORMATS[name]


def _by_extension(path: Path, need: str) -> ControllerFormat | None:
    suffix = path.suffix.lower()
    for fmt in FORMATS.values():
        if suffix in fmt.extensions and getattr(fmt, need) is not None:
            return fmt
    return None


def read_controller(path: str | Path, fmt: str | None = None) -> Controller:
    """Read the controller in ``path``: format ``fmt``, else by extension, else by the file's first bytes."""
    p = Path(path)
    if p.is_dir():
        raise ControllerError(f"controller file {p} is a folder")
    if p.exists() and not p.is_file():  # /dev/zero, a pipe: reading would never end
        raise ControllerError(f"controller file {p} is not a regular file (a device or a pipe)")
    try:
        with p.open("rb") as fh:
            head = fh.read(4096)
    except OSError as exc:
        raise ControllerError(f"cannot read controller file {p}: {exc.strerror}") from exc
    if fmt is not None:
        chosen = format_named(fmt)
    else:
        chosen = _by_extension(p, "read") or next(
            (f for f in FORMATS.values() if f.read is not None and f.sniff is not None and f.sniff(head)), FORMATS["json"]
        )
    if chosen.read is None:
        raise ControllerError(f"the {chosen.name} format can be written, not read")
    try:
        return chosen.read(p)
    except ControllerError as exc:
        msg = str(exc)
        raise ControllerError(msg if str(p) in msg else f"controller file {p}: {msg}") from exc


def write_controller(controller: Controller, path: str | Path, fmt: str | None = None) -> ControllerFormat:
    """Write ``controller`` to ``path`` in format ``fmt``, else the one its extension names; returns the format."""
    p = Path(path)
    chosen = format_named(fmt) if fmt is not None else _by_extension(p, "write")
    if chosen is None and _by_extension(p, "read") is not None:
        chosen = _by_extension(p, "read")  # a read-only format: said so below
    if chosen is None:
        writable = [f"{f.name} ({', '.join(f.extensions)})" for f in FORMATS.values() if f.write is not None]
        raise ControllerError(f"cannot tell the format of {p} from its extension; writable: {', '.join(writable)}")
    if chosen.write is None:
        raise ControllerError(f"the {chosen.name} format can be read, not written")
    from ..atomic import replacing

    with replacing(p) as tmp:  # an interrupted write keeps the old file
        chosen.write(controller, tmp)
    return chosen
