"""Files written whole or not at all.

Every file the tool writes (a converted controller, a result, a table, a figure) goes to a
temporary file in the same folder, is flushed to disk and renamed onto its name, so an
interruption (Ctrl-C, SIGTERM, a full disk, an error half-way) leaves the old file or the
new one, never part of one.  The rename is atomic on one file system, which the same
folder guarantees.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path

__all__ = ["replacing", "write_text"]


@contextlib.contextmanager
def replacing(path: str | Path) -> Iterator[Path]:
    """A fresh temporary path beside ``path`` (same suffix, so writers that go by it still
    work), renamed onto ``path`` when the block ends normally and removed when it raises.
    The new file keeps an existing file's permissions, else the umask's."""
    p = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", suffix=p.suffix or ".tmp", dir=p.parent if str(p.parent) else ".")
    os.close(fd)
    try:
        yield Path(tmp)
        try:
            mode = p.stat().st_mode & 0o7777
        except OSError:
            umask = os.umask(0)
            os.umask(umask)
            mode = 0o666 & ~umask
        os.chmod(tmp, mode)
        with open(tmp, "rb+") as fh:  # on disk before the name moves
            os.fsync(fh.fileno())
        os.replace(tmp, p)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def write_text(path: str | Path, text: str, newline: str | None = None) -> None:
    """``Path(path).write_text(text)``, whole or not at all."""
    with replacing(path) as tmp, open(tmp, "w", newline=newline) as fh:
        fh.write(text)
