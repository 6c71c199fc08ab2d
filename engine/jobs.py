"""Resumable runs of independent jobs: one JSON record per job, written as it finishes.

A job is a spec (anything with a ``key`` and ``to_json()``) and a function that turns it
into a JSON-ready record.  :func:`run_jobs` runs the specs on an executor
(:mod:`engine.executors`: this process, local processes or Dask), writes each record to
``DIR/runs/<key>.json`` whole or not at all (:mod:`engine.atomic`), and with
``resume=True`` keeps the records already there: a file that is not a record (truncated,
not an object, a field its ``check`` refuses) is run again and reported, and a record made
with other settings is an error, never silently mixed in.  Sweeps (:mod:`engine.experiment`)
and the ARCH-COMP suite (:mod:`engine.suite`) are both this, with their own records and
tables.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Callable, Iterable

from .atomic import write_text
from .executors import Executor, InlineExecutor

__all__ = ["JobError", "run_jobs", "load_records", "record_problem", "number", "one_of", "instance_of", "run_path"]


class JobError(ValueError):
    """Jobs cannot run as asked (an output folder that holds other results, bad settings)."""


def run_path(out_dir: str | Path, spec) -> Path:
    return Path(out_dir) / "runs" / f"{spec.key}.json"


def load_records(
    out_dir: str | Path,
    specs: Iterable,
    check: Callable[[dict], str | None] | None = None,
    on_invalid: Callable[[object, Path, str], None] | None = None,
) -> dict[str, dict]:
    """The finished records of ``specs`` found in ``out_dir``, by key; a record made with
    other settings is an error, not silently reused.

    A file that is not a record (unreadable or truncated JSON, not an object, or one that
    ``check`` refuses: it returns why) is left out, so that it is run again, and
    ``on_invalid(spec, path, why)`` is told.
    """
    out: dict[str, dict] = {}
    for spec in specs:
        path = run_path(out_dir, spec)
        if not path.is_file():
            continue
        try:
            doc = json.loads(path.read_text())
        except (OSError, UnicodeDecodeError, RecursionError, json.JSONDecodeError) as exc:
            why = f"not readable JSON ({exc.msg if isinstance(exc, json.JSONDecodeError) else type(exc).__name__})"
        else:
            if not isinstance(doc, dict):
                why = f"holds a JSON {type(doc).__name__}, not a record"
            elif doc.get("spec") != spec.to_json():
                raise JobError(
                    f"{path} was made with other settings ({doc.get('spec')}); resume with the same settings or use another folder"
                )
            else:
                why = check(doc) if check is not None else None
        if why is None:
            out[spec.key] = doc
        elif on_invalid is not None:
            on_invalid(spec, path, why)
    return out


def run_jobs(
    specs: list,
    out_dir: str | Path,
    run: Callable[[object], dict],
    check: Callable[[dict], str | None] | None = None,
    executor: Executor | None = None,
    resume: bool = False,
    on_event: Callable[[str, object, dict], None] | None = None,
    what: str = "run",
) -> list[dict]:
    """Run ``specs`` with ``run`` (skipping finished ones when ``resume``), write each record as
    it finishes; the records in ``specs`` order.

    ``on_event(kind, spec, record)`` reports ``"skipped"`` (already done), ``"done"`` and
    ``"invalid"`` (a file that is not a record, run again: the record is ``{"path", "why"}``).
    ``what`` names the whole in messages (``"sweep"``, ``"suite"``).
    """
    out = Path(out_dir)
    (out / "runs").mkdir(parents=True, exist_ok=True)
    invalid = None if on_event is None else (lambda spec, path, why: on_event("invalid", spec, {"path": str(path), "why": why}))
    done = load_records(out, specs, check, invalid)
    if done and not resume:
        raise JobError(f"{out} already holds results of this {what}; pass --resume to finish it, or use another folder")
    for spec in specs:
        if spec.key in done and on_event is not None:
            on_event("skipped", spec, done[spec.key])
    todo = [s for s in specs if s.key not in done]
    for spec, record in (executor or InlineExecutor()).imap_unordered(run, todo):
        write_text(run_path(out, spec), json.dumps(record, indent=1))
        done[spec.key] = record
        if on_event is not None:
            on_event("done", spec, record)
    return [done[s.key] for s in specs]


# ------------------------------------------------------------------ record checks


def record_problem(doc: dict, fields: dict) -> str | None:
    """Why ``doc`` is not a record with ``fields`` (name -> a check of the value, which
    returns a description of what it wants when the value fails), or None."""
    for name, want in fields.items():
        if name not in doc:
            return f"no {name!r}"
        problem = want(doc[name])
        if problem is not None:
            return f"{name!r} is {doc[name]!r}, not {problem}"
    return None


def number(lo: float = -math.inf, hi: float = math.inf, none: bool = False):
    """A check: a finite number (not a boolean) in ``[lo, hi]`` (or null when ``none``)."""
    def check(v):
        ok = (v is None and none) or (isinstance(v, (int, float)) and not isinstance(v, bool)
                                      and math.isfinite(v) and lo <= v <= hi)
        return None if ok else f"a finite number in [{lo:g}, {hi:g}]" + (" or null" if none else "")
    return check


def one_of(*words, none: bool = False):
    """A check: one of ``words`` (or null when ``none``)."""
    def check(v):
        return None if v in words or (v is None and none) else "one of " + ", ".join(map(repr, words))
    return check


def instance_of(kind, what: str, none: bool = False):
    """A check: an instance of ``kind`` (said as ``what``; or null when ``none``)."""
    def check(v):
        return None if isinstance(v, kind) or (v is None and none) else what
    return check
