import os
import socket
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

# The CLI's progress lines start after VITL_PROGRESS_S seconds of work (10 off a terminal): on a
# loaded machine a command that takes 2 s idle takes more, and its stderr would hold lines that
# tests reading stderr for errors must not see.  Off here (in this process and its subprocesses);
# the tests of the progress display set it themselves.
os.environ["VITL_PROGRESS_S"] = "1e9"


@pytest.fixture(scope="session")
def acc():
    from scenes import get_scene

    return get_scene("acc")


def free_port() -> int:
    """A loopback port nobody listens on (for viewer tests)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


LIMIT_SCALE = float(os.environ.get("VITL_TEST_LIMIT_SCALE", "5"))
"""Safety-net time limits (a subprocess's, a wait's) are this many times what an idle machine needs:
they only catch a hang, and the machines here are shared (``make test`` must pass with the cores
loaded by other work).  No test asserts on elapsed time."""


def limit(seconds: float) -> float:
    """A safety-net time limit of ``seconds`` on an idle machine, scaled for a loaded one (:data:`LIMIT_SCALE`)."""
    return seconds * LIMIT_SCALE
