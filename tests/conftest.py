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


@pytest.fixture(scope="session")
def dp_more_repair(tmp_path_factory, worker_id):
    """``vitl learn arch-double-pendulum-more --quiet --out FILE`` (the repair of the shipped, violated
    network: minutes), run once for the whole test run: the workers of ``-n 2`` share its file (the
    first to ask runs it under a lock, the others read what it wrote).  Returns (exit code, the
    file, stderr's tail); each test asserts what it needs of them."""
    import json
    import subprocess

    import filelock

    root = tmp_path_factory.getbasetemp()
    if worker_id != "master":  # xdist: every worker's base folder is a child of one shared folder
        root = root.parent
    out, record = root / "dp_more_repair.json", root / "dp_more_repair.run.json"
    with filelock.FileLock(str(record) + ".lock"):
        if not record.exists():
            p = subprocess.run([sys.executable, "-m", "vitl_viz", "learn", "arch-double-pendulum-more", "--quiet",
                                "--out", str(out)], cwd=ROOT, capture_output=True, text=True, timeout=limit(1200))
            record.write_text(json.dumps({"returncode": p.returncode, "stderr": p.stderr[-2000:]}))
    run = json.loads(record.read_text())
    return run["returncode"], out, run["stderr"]
