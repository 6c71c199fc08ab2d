"""``vitl``: headless learning, verification and simulation.

This module parses the arguments, calls the engine and prints: what is computed or
written is the engine's (results and partial results: :mod:`engine.pipeline`; jobs:
:func:`engine.jobs.run_jobs` for ``experiment``, ``suite`` and ``bench``; the baselines'
evaluation: :func:`engine.experiment.evaluate_controller`), whether the viewer can
listen is :func:`vitl_viz.serve.check_bindable`'s; :class:`Progress` is the one
progress display.  Arguments are parsed before numpy or the engine is imported.

Exit status: 0 success (for ``verify``: reach-avoid proved), 1 not proved /
learning stopped without a proof, 2 bad input (one line on stderr, no traceback).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import signal
import sys
import warnings
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import numpy as np


EXIT_OK, EXIT_NOT_PROVED, EXIT_BAD_INPUT, EXIT_INTERNAL = 0, 1, 2, 3


class BadInput(Exception):
    """Raised for anything the user can fix; printed as one line, exit status 2."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line, exit 2 (argparse prints usage too)
        raise BadInput(f"{self.prog}: {message}")


# ------------------------------------------------------------------- helpers


def _scene(name: str):
    from engine.scene import SceneError
    from scenes import get_scene

    try:
        return get_scene(name)
    except SceneError as exc:
        raise BadInput(str(exc)) from exc


_NUMBER = re.compile(r"[+-]?(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?|[+-]?(inf|nan)", re.IGNORECASE)
"""A plain decimal number (no Python-only spellings such as ``1_0``); inf/nan parse, and are refused later."""


def _parse_theta(text: str, size: int) -> np.ndarray:
    import numpy as np

    parts = text.replace(" ", "").split(",")
    empty = [i for i, p in enumerate(parts, 1) if p == ""]
    if empty:
        raise BadInput(f"--theta has an empty field at position {empty[0]} in {text!r}")
    bad = [p for p in parts if not _NUMBER.fullmatch(p)]
    if bad:
        raise BadInput(f"--theta must be comma-separated numbers, got {bad[0]!r} in {text!r}")
    theta = np.array([float(p) for p in parts])
    if theta.size != size:
        raise BadInput(f"--theta needs {size} numbers for this scene's controller, got {theta.size}")
    if not np.all(np.isfinite(theta)):
        raise BadInput(f"--theta must be finite numbers, got {text!r}")
    return theta


def _controller(args, scene):
    from engine.controllers import ControllerError
    from engine.formats import read_controller

    if args.theta is None and args.controller is None and getattr(scene, "controller", None) is not None:
        return scene.controller  # the scene's shipped controller
    if (args.theta is None) == (args.controller is None):
        raise BadInput("give exactly one of --theta a,b,... or --controller FILE.json")
    try:
        if args.theta is not None:
            return scene.template.build(_parse_theta(args.theta, scene.template.size))
        ctrl = read_controller(args.controller)
    except ControllerError as exc:
        raise BadInput(str(exc)) from exc
    learned_on = _result_scene(args.controller)
    if learned_on is not None and learned_on != scene.name:
        raise BadInput(
            f"{args.controller} is a result learned on scene {learned_on!r}, not {scene.name!r} "
            "(its controller was proved for that scene; give its 'controller' object in a file of its own "
            "to use it here)"
        )
    if ctrl.n != scene.problem.system.n or ctrl.m != scene.problem.system.m:
        raise BadInput(
            f"controller maps {ctrl.n} states to {ctrl.m} inputs; scene {scene.name!r} has "
            f"{scene.problem.system.n} states and {scene.problem.system.m} inputs"
        )
    return ctrl


MAX_HORIZON = 100_000
"""Most control periods a command takes (``verify acc --horizon 100000`` takes ~4 s and
~0.4 GB; ten times that ran for minutes and took gigabytes)."""

MAX_TRAJECTORY_BYTES = 2 * 1024**3
"""Most memory ``simulate`` may hold for its recorded states (N runs x 20 per period)."""


def _problem(args, scene):
    horizon = getattr(args, "horizon", None)
    if horizon is None:
        _check_horizon(scene.problem.horizon)
        return scene.problem
    if horizon < 1:
        raise BadInput(f"--horizon must be at least 1, got {horizon}")
    _check_horizon(horizon)
    return scene.problem.with_horizon(horizon)


def _check_horizon(horizon: int) -> None:
    if horizon > MAX_HORIZON:
        raise BadInput(f"a horizon of {horizon} periods is beyond the limit of {MAX_HORIZON:,}")


def _check_seed(seed: int) -> None:
    if not 0 <= seed < 2**32:
        raise BadInput(f"--seed must be in 0..{2**32 - 1}, got {seed}")


def _check_learnable(scene, ref: str) -> None:
    """What makes learning pointless is said before any of it is done (``ref``: what the user typed):
    :meth:`engine.scene.Scene.why_not_learnable`, the check the viewer's *Start* makes too."""
    where = f"scene {scene.name!r}" if ref == scene.name else f"scene file {ref}"
    _check_horizon(scene.problem.horizon)
    why = scene.why_not_learnable()
    if why is not None:
        raise BadInput(f"{where}: {why}")


def _result_scene(path: str) -> str | None:
    """The scene a ``vitl learn --out`` result file names (None for a plain controller file)."""
    try:
        obj = json.loads(Path(path).read_text())
    except (OSError, ValueError, RecursionError):
        return None
    if isinstance(obj, dict) and "controller" in obj and "type" not in obj and isinstance(obj.get("scene"), str):
        return obj["scene"]
    return None


def _verifier_choice(args, strategy: str | None = None):
    """The ``--strategy``, ``--settings``, ``--order`` ... flags as an
    :class:`engine.reach.strategy.VerifierChoice` (``strategy``: the command's default)."""
    from engine.reach.strategy import VerifierChoice

    settings = args.settings
    try:
        if settings not in ("scene", "auto"):
            settings = VerifierChoice.read_settings(settings)
        return VerifierChoice(strategy=args.strategy or strategy or "auto", settings=settings, order=args.order,
                              substeps=args.substeps, abstraction=args.abstraction, degree=args.degree,
                              time_pieces=args.time_pieces, split=args.split, budget=args.budget, time_limit=args.time_limit)
    except ValueError as exc:
        raise BadInput(str(exc)) from exc


def _verify_options(args, scene, problem, controller, strategy: str | None = None, start=None):
    """The verifier options the flags ask for, for ``scene`` (its settings, or ``start``, are the
    starting point under ``--settings scene``)."""
    try:
        return _verifier_choice(args, strategy).options(scene.verify_options if start is None else start, problem, controller)
    except ValueError as exc:
        raise BadInput(str(exc)) from exc


def _settings_record(res, options):
    """What ``--json``'s ``"settings"`` holds: the settings that decided (the strategy's record), else
    the fixed settings run (None for options that cannot be written as data)."""
    if "settings" in res.info:
        return res.info["settings"]
    from engine.reach.strategy import settings_to_json

    try:
        return settings_to_json(options)
    except ValueError:
        return None


def _fmt_values(values: dict[str, float]) -> str:
    return "  ".join(f"{k}={v:+.4e}" for k, v in values.items())


def _pct(x: float) -> str:
    return f"{100 * x:.1f} %"


# ------------------------------------------------------------------ commands


def cmd_scenes(args) -> int:
    from scenes import list_scenes

    for sc in list_scenes():
        p = sc.problem
        print(f"{sc.name:<12} {sc.title}  [{p.system.n} states, horizon {p.horizon}, period {p.system.period} s]")
    return EXIT_OK


def cmd_verify(args) -> int:
    scene = _scene(args.scene)
    ctrl = _controller(args, scene)
    problem = _problem(args, scene)
    from engine.clock import work_clock
    from engine.reach import verify

    from engine.reach.split import split_summary
    from engine.reach.strategy import on_executor

    options = _verify_options(args, scene, problem, ctrl)
    with _executor(args) as executor, work_clock() as clock:  # time_s: the verification, not the first imports
        res = verify(problem, ctrl, on_executor(options, executor))
    if args.json:
        doc = res.to_json(vertices=args.vertices, models=args.models)
        print(json.dumps({**doc, "proved": res.proved, "violated": res.violated, "time_s": clock.work_s,
                          "import_s": clock.imports_s, "settings": _settings_record(res, options),
                          "split": split_summary(res.info, leaves=args.leaves)}))
    else:
        print(f"{res.verdict.kind}: {res.verdict.reason}")
        if "settings_text" in res.info:
            print(f"settings: {res.info['settings_text']}")
    return EXIT_OK if res.proved else EXIT_NOT_PROVED


def cmd_bench(args) -> int:
    import tempfile

    from .bench import markdown_table, plan_bench, run_bench

    try:
        specs = plan_bench(args.only, _verifier_choice(args).to_json())
    except ValueError as exc:
        raise BadInput(str(exc)) from exc
    if args.resume and not args.out:
        raise BadInput("--resume needs --out: the folder whose finished cases to keep")
    with tempfile.TemporaryDirectory(prefix="vitl-bench-") as scratch:  # without --out the records are only the table's
        out, executor = _sweep_setup(args, len(specs), args.out or scratch)
        print(f"bench {args.suite}: {len(specs)} case{'s' * (len(specs) != 1)} on {executor.describe()}" + (f", writing {out}/" if args.out else ""),
              file=sys.stderr)
        records = _run_jobs(args, executor, run_bench, specs, out, "cases", "case",
                            lambda spec, rec: f"reachnn-{spec.case} ... {rec['verdict']} in {rec['time_s']:.2f} s, "
                                              f"{rec['process_s']:.2f} s as a process")
    print(markdown_table(records))
    if args.out:
        print(f"wrote {out / 'reachnn.md'}, {out / 'reachnn.csv'} and {len(records)} case files in {out / 'runs'}", file=sys.stderr)
    return EXIT_OK


def cmd_simulate(args) -> int:
    scene = _scene(args.scene)
    ctrl = _controller(args, scene)
    problem = _problem(args, scene)
    if args.n < 1:
        raise BadInput(f"--n must be at least 1, got {args.n}")
    _check_seed(args.seed)
    substeps = 20
    per_run = (problem.horizon * substeps + 1) * problem.system.n * 8
    if args.n * per_run > MAX_TRAJECTORY_BYTES:
        raise BadInput(
            f"--n {args.n} over {problem.horizon} periods would hold {args.n * per_run / 1024**3:.1f} GiB of states; "
            f"the limit is {MAX_TRAJECTORY_BYTES / 1024**3:.0f} GiB (at most --n {MAX_TRAJECTORY_BYTES // per_run} here)"
        )
    from engine.simulate import simulate

    res = simulate(problem, ctrl, n=args.n, seed=args.seed, substeps=substeps)
    if args.json:
        print(json.dumps(res.to_json()))
    else:
        diverged = int(res.diverged.sum())
        note = f" ({diverged} diverged: their states stopped being finite)" if diverged else ""
        print(f"{args.n} simulations, horizon {problem.horizon}: safe rate {_pct(res.safe_rate)}, goal rate {_pct(res.goal_rate)}{note}")
    return EXIT_OK


def _summary_table(rows: list[tuple]) -> str:
    head = ("method", "iterations", "safe rate", "goal rate", "verified", "X_I fraction", "time")
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join("---" for _ in head) + "|"]
    lines += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join(lines)


def _with_xi_depth(scene, depth: int | None):
    """``scene`` with its X_I search capped at ``depth`` rounds (``--xi-depth``)."""
    if depth is None:
        return scene
    import dataclasses

    if not 0 <= depth <= 20:
        raise BadInput(f"--xi-depth must be in 0..20, got {depth}")
    return dataclasses.replace(scene, partition_options=dataclasses.replace(scene.partition_options, max_depth=depth))


def cmd_learn(args) -> int:
    scene = _with_xi_depth(_scene(args.scene), args.xi_depth)
    _check_seed(args.seed)
    for flag, value in (("--template", args.template), ("--init", args.init)):
        if value is not None and not args.from_scratch:
            raise BadInput(f"{flag} goes with --from-scratch (the network learned from a random start)")
    if args.from_scratch:
        try:
            scene = scene.from_scratch(args.template, seed=args.seed, init=args.init)
        except ValueError as exc:
            raise BadInput(str(exc)) from exc
    overrides = {"seed": args.seed}
    if args.gradient is not None:
        overrides["gradient"] = args.gradient
    if args.train_layers is not None:
        overrides["train_layers"] = _train_layers(scene, args.train_layers)
        overrides["train_biases"] = False  # the flags given replace the scene's choice (unless --biases-only)
    if args.biases_only:
        overrides["train_biases"] = True
    if args.max_iter is not None:
        if args.max_iter < 0:
            raise BadInput(f"--max-iter must be >= 0, got {args.max_iter}")
        overrides["max_iter"] = args.max_iter
    from engine.gradient import supports
    from engine.learn import free_parameters

    try:
        options = scene.learn_options(args.metric, **overrides)
        metric = options.make_metric(scene.problem)
        free_parameters(scene.template, options.train_layers, options.train_biases)  # what the learner will check
        why = supports(scene.problem, scene.template, scene.learning_verifier, metric) if options.gradient_kind == "autodiff" else None
        if why is not None:
            raise ValueError(f"--gradient autodiff: {why}; use --gradient fd or spsa")
    except (ValueError, TypeError) as exc:
        raise BadInput(str(exc)) from exc
    _check_learnable(scene, args.scene)
    choice = _verifier_choice(args, "fixed")
    if choice != type(choice)(strategy="fixed"):  # the flags change what each iteration's verification uses
        import dataclasses

        # one verifier, the flags' (from the settings learning uses), for the iterations and the proof
        scene = dataclasses.replace(scene, learn_verify_options=None, verify_options=_verify_options(
            args, scene, scene.problem, None, "fixed", start=scene.learning_verifier))
    if args.out is not None:
        _check_writable(args.out, args.force)
    from engine.pipeline import partial_result, run_learning

    quiet = args.quiet
    start = ""
    if scene.template_spec:
        start = f", from scratch ({scene.template_spec}, {scene.template.size} parameters, {scene.init} init"
        if scene.init == "trim":
            start += ": output biases at the equilibrium input u* = [" + ", ".join(f"{u:.6g}" for u in scene.trim_input()) + "]"
        start += ")"
        if options.curriculum:
            start += f", curriculum {'/'.join(map(str, options.curriculum))} periods first"
    print(f"learning {scene.name} ({scene.title}) with the {options.metric} metric, {options.gradient_kind} gradients, "
          f"seed {options.seed}, horizon {scene.problem.horizon}{start}")
    history = []

    def on_iteration(it):
        history.append(it)
        if not quiet:
            stage = ("" if it.horizon is None else f"  (first {it.horizon} periods)") + ("  (undone: a cliff)" if it.backtracked else "")
            print(f"iter {it.index:4d}  {_fmt_values(it.values)}  {it.verdict.kind:<11}  {_fmt_theta(it.theta)}  {1e3 * it.time_s:.1f} ms{stage}",
                  flush=True)

    def on_partition(part):
        counts = ", ".join(f"{v} {k}" for k, v in sorted(part.counts().items()))
        print(f"X_I search: depth {part.depth}, {len(part.cells)} cells ({counts}), proved fraction {part.proved_fraction:.3f}", flush=True)

    try:
        result = run_learning(scene, options, on_iteration=on_iteration, on_partition=on_partition)
    except BaseException as exc:
        # whatever stopped the run (an error, Ctrl-C, SIGTERM), the iterations done so far are not lost
        if args.out is not None and history:
            where, _ = _write_result(args.out, partial_result(scene, options, history, exc))
            print(f"vitl: the run stopped after {len(history)} iterations; what it had is in {where}", file=sys.stderr)
        raise
    final = result.final
    print(f"{final.verdict.kind}: {final.verdict.reason}")
    print(f"controller: {result.controller.describe(scene.problem.system.state_names)}")
    row = (
        f"ours ({options.metric})",
        final.index if final.proved else f"> {final.index}",
        _pct(result.simulation.safe_rate),
        _pct(result.simulation.goal_rate),
        final.verdict.kind,
        f"{result.partition.proved_fraction:.3f}",
        f"{result.time_s:.2f} s",
    )
    print(_summary_table([row]))
    if "repair" in result.extra:
        print(_fmt_repair(result.extra["repair"]))
    if args.out is not None:
        where, why = _write_result(args.out, result.to_json())
        if why is not None:
            raise BadInput(f"cannot write {args.out} ({why}); the result was written to {where} instead")
        print(f"wrote {args.out}")
    return EXIT_OK if final.proved else EXIT_NOT_PROVED


def _train_layers(scene, text: str) -> tuple[int, ...]:
    """``--train-layers``: ``last``, ``all`` or comma-separated layer numbers (1 = the input side)."""
    slices = getattr(scene.template, "layer_slices", None)
    if slices is None:
        raise BadInput(f"--train-layers needs a network controller; scene {scene.name!r} has none (its template is {type(scene.template).__name__})")
    count = len(slices())
    words = [w.strip() for w in text.split(",")]
    layers = []
    for w in words:
        if w == "last":
            layers.append(count)
        elif w == "all":
            layers.extend(range(1, count + 1))
        elif w.isdigit() and 1 <= int(w) <= count:
            layers.append(int(w))
        else:
            raise BadInput(f"--train-layers takes 'last', 'all' or layer numbers in 1..{count} (the network has {count} layers), got {text!r}")
    if len(set(layers)) != len(layers):
        raise BadInput(f"--train-layers names a layer twice: {text!r}")
    return tuple(layers)


def _fmt_theta(theta) -> str:
    """theta for a progress line: every entry when there are few, else its size and norm."""
    if theta.size <= 8:
        return "theta=[" + ", ".join(f"{t:.4f}" for t in theta) + "]"
    import numpy as np

    return f"theta: {theta.size} entries, |theta| = {float(np.linalg.norm(theta)):.6g}"


def _fmt_repair(rep: dict) -> str:
    """The repair report as lines: how far the network moved from the scene's (:func:`engine.repair.report_lines`)."""
    from engine.repair import report_lines

    return "\n".join(report_lines(rep))


_TERMINATED: list = []
"""Set (non-empty) once SIGTERM arrived while :func:`main` handles it: the engine's next checkpoint
and the command's end raise :class:`KeyboardInterrupt` however the first raise fared."""


def _sigterm_interrupts():
    """Make SIGTERM stop a run like Ctrl-C (so that what it has is written); the old handler.

    The handler raises :class:`KeyboardInterrupt` where it lands, except inside an import: an
    exception raised there leaves CPython thinking an interrupt went unhandled (the process then
    ends by SIGINT, exit -2, however it was handled), so the signal comes again 50 ms later.  A
    raise that compiled code swallows (a Cython function that prints and ignores it) is not
    lost either: the flag makes the next checkpoint (:func:`engine.cancel.checkpoint`) and the
    command's end raise it again."""
    import threading

    if threading.current_thread() is not threading.main_thread():
        return None
    _TERMINATED.clear()

    def again(signum):
        if _TERMINATED and signal.getsignal(signal.SIGTERM) is interrupt:
            os.kill(os.getpid(), signum)

    def interrupt(signum, frame):
        _TERMINATED.append(signum)
        if _importing(frame):
            threading.Timer(0.05, again, (signum,)).start()
            return
        raise KeyboardInterrupt

    def unraisable(u, default=sys.unraisablehook):  # the swallowed raise: said once, as "interrupted"
        if not (_TERMINATED and isinstance(u.exc_value, KeyboardInterrupt)):
            default(u)

    sys.unraisablehook = unraisable  # main puts the one before back, with the old handler
    return signal.signal(signal.SIGTERM, interrupt)


def _importing(frame) -> bool:
    """Whether ``frame`` (a signal handler's) is inside the import machinery."""
    while frame is not None:
        if frame.f_code.co_filename.startswith("<frozen importlib"):
            return True
        frame = frame.f_back
    return False


def _raise_if_terminated() -> None:
    if _TERMINATED:
        raise KeyboardInterrupt


def _write_result(path: str, obj: dict) -> tuple[str, str | None]:
    """:func:`engine.pipeline.write_document`; nowhere to write it is bad input."""
    from engine.pipeline import write_document

    try:
        return write_document(path, obj)
    except OSError as exc:
        raise BadInput(str(exc)) from exc


def cmd_lqr(args) -> int:
    scene = _with_xi_depth(_scene(args.scene), args.xi_depth)
    from engine.baselines.lqr import lqr_controller
    from engine.experiment import evaluate_controller

    _check_seed(args.seed)
    _check_learnable(scene, args.scene)
    if args.out is not None:
        _check_writable(args.out, args.force)
    try:
        ctrl = lqr_controller(scene.problem)
    except ValueError as exc:
        raise BadInput(f"{args.scene}: {exc}") from exc
    ev = evaluate_controller(scene, ctrl, args.seed, n_simulations=500)  # experiment's baseline columns, at full X_I depth
    res, part, sim = ev.reach, ev.partition, ev.simulation
    print(f"controller: {ctrl.describe(scene.problem.system.state_names)}")
    print(f"{res.verdict.kind}: {res.verdict.reason}")
    print(_summary_table([("LQR", "-", _pct(sim.safe_rate), _pct(sim.goal_rate), res.verdict.kind, f"{part.proved_fraction:.3f}", "-")]))
    if args.out is not None:
        where, why = _write_result(args.out, ctrl.to_json())
        if why is not None:
            raise BadInput(f"cannot write {args.out} ({why}); the controller was written to {where} instead")
        print(f"wrote {args.out}")
    return EXIT_OK


class Progress:
    """The one progress display, on stderr: where long work is, and how many of a command's jobs are done.

    Where the work is (``vitl: cell 5 of 16 · period 3 of 20``) comes from the engine's
    checkpoints (:func:`engine.cancel.reporting` calls :meth:`report`): nothing for work that
    ends within ``VITL_PROGRESS_S`` seconds (default 3 on a terminal, 10 otherwise); then, on a
    terminal, one line rewritten at most 5 times a second, else a line every ``VITL_PROGRESS_S``
    seconds.  A command that runs jobs (:func:`engine.jobs.run_jobs`: ``experiment``, ``suite``,
    ``bench``) opens a bar with :meth:`jobs` and moves it with :meth:`advance` as each job is
    done (one line per job when stderr is not a terminal).  What it shows is the work's
    position only: no verdict depends on it."""

    def __init__(self, stream=None, width: int = 28):
        import time

        self.stream = stream or sys.stderr
        self.tty = hasattr(self.stream, "isatty") and self.stream.isatty()
        every = os.environ.get("VITL_PROGRESS_S")
        try:
            self.every = float(every) if every is not None else (3.0 if self.tty else 10.0)
        except ValueError:
            raise BadInput(f"VITL_PROGRESS_S must be a number of seconds, got {every!r}") from None
        self.t0 = time.monotonic()
        self.next = self.t0 + self.every
        self.shown = False
        self.width, self.total, self.label, self.count = width, 0, "", 0

    def report(self, where: str) -> None:
        import time

        now = time.monotonic()
        if now < self.next:
            return
        self.next = now + (0.2 if self.tty else self.every)
        self._line(f"vitl: {where}  ({now - self.t0:.0f} s)", end=False)

    def jobs(self, total: int, label: str) -> "Progress":
        """Open the bar of ``total`` jobs, named ``label`` (``runs``, ``instances``, ``cases``)."""
        import time

        self.total, self.label, self.count, self.jobs_t0 = total, label, 0, time.monotonic()
        return self

    def _bar(self) -> tuple[str, float]:
        import time

        filled = int(round(self.width * self.count / max(self.total, 1)))
        return f"{self.label} [{'#' * filled}{'-' * (self.width - filled)}] {self.count}/{self.total}", time.monotonic() - self.jobs_t0

    def advance(self, message: str) -> None:
        """One job more is done (or found done): the bar and ``message``."""
        self.count += 1
        bar, elapsed = self._bar()
        self._line(f"{bar}  {elapsed:6.1f} s  {message}", end=self.count >= self.total)

    def finish(self) -> None:
        """Every job is done: the bar's last line, with the time they took."""
        bar, elapsed = self._bar()
        self._line(f"{bar} done in {elapsed:.1f} s", end=True)

    def note(self, message: str) -> None:
        """A line of its own (not a step of the bar)."""
        self._line(f"{self.label}: {message}", end=True)

    def _line(self, line: str, end: bool) -> None:
        """``line`` on stderr: on a terminal over the line shown (kept when ``end``), else a line of its own."""
        if self.tty:
            self.stream.write("\r\x1b[2K" + line + ("\n" if end else ""))
        else:
            self.stream.write(line + "\n")
        self.stream.flush()
        self.shown = not end

    def clear(self) -> None:
        if self.shown and self.tty:
            self.stream.write("\r\x1b[2K")
            self.stream.flush()


def _run_message(rec: dict) -> str:
    its = "" if rec["iterations"] is None else f", {rec['iterations']} {'episodes' if rec['method'] == 'ddpg' else 'iterations'}"
    return f"{rec['method']} seed {rec['seed']}: {rec['verdict']}{its}, safe {_pct(rec['safe_rate'])}, goal {_pct(rec['goal_rate'])}"


def cmd_experiment(args) -> int:
    scene = _scene(args.scene)
    from functools import partial

    from engine.experiment import Budget, ExperimentError, markdown_table, plan, run_sweep, summarize
    from scenes import get_scene

    from .figures import write_figures

    _check_learnable(scene, args.scene)
    scene_ref = args.scene if scene.name == args.scene else str(Path(args.scene).resolve())
    try:
        budget = Budget(max_iter=args.max_iter, ddpg_episodes=args.ddpg_episodes, n_simulations=args.simulations)
        specs = plan(scene_ref, [m for m in args.methods.split(",") if m], args.seeds, budget)
    except ExperimentError as exc:
        raise BadInput(str(exc)) from exc
    out, executor = _sweep_setup(args, len(specs))
    print(f"experiment {scene.name}: {len(specs)} runs ({args.methods}; {args.seeds} seeds) on {executor.describe()}, writing {out}/")
    records = _run_jobs(args, executor, partial(run_sweep, load_scene=get_scene), specs, out, "runs", "run",
                        lambda spec, rec: _run_message(rec))
    figures = write_figures(scene, records, out)
    print(markdown_table(summarize(records)), end="")
    print(f"wrote {out / 'results.md'}, {out / 'results.csv'}, {len(records)} run files in {out / 'runs'}, "
          + ", ".join(p.name for p in figures))
    return EXIT_OK


def _out_folder(path: str, sub: str = "runs") -> Path:
    """The ``--out`` folder, created now (with its ``sub`` folder), so that one that cannot be is
    refused before any work."""
    out = Path(path)
    if out.exists() and not out.is_dir():
        raise BadInput(f"--out {out} is a file, not a folder")
    try:
        (out / sub).mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise BadInput(f"cannot create the folder {out}: {exc.strerror or exc}") from exc
    return out


MAX_FALSIFY = 1_000_000
"""Falsification runs an instance may ask for (each a dense simulation)."""


def _sweep_setup(args, runs: int, out: str | None = None):
    """The output folder (``out``, else ``--out``) and the executor of a command's jobs (``--workers``,
    ``--scheduler``), checked."""
    if args.workers < 1:
        raise BadInput(f"--workers must be >= 1, got {args.workers}")
    if runs < 1:
        raise BadInput("nothing to run: the selection is empty")
    out = _out_folder(out or args.out)
    return out, _executor(args, runs)


def _executor(args, jobs: int | None = None):
    """The executor ``--workers`` (at most ``jobs`` of them) and ``--scheduler`` ask for (:mod:`engine.executors`), checked."""
    from engine.executors import make_executor

    if args.workers < 1:
        raise BadInput(f"--workers must be >= 1, got {args.workers}")
    try:
        return make_executor(args.workers if jobs is None else min(args.workers, jobs), args.scheduler)
    except (ConnectionError, RuntimeError) as exc:
        raise BadInput(str(exc)) from exc


def _run_jobs(args, executor, run, specs: list, out: Path, label: str, what: str, message) -> list[dict]:
    """``run(specs, out, executor=, resume=, on_event=)`` (a sweep, a suite, a bench: each
    :func:`engine.jobs.run_jobs`) with the progress bar of ``label``; its records.  Each job
    done or found done moves the bar with ``message(spec, record)``; a file in ``out`` that is
    not a finished ``what`` is said, and run again."""
    from engine.jobs import JobError

    bar = args.progress.jobs(len(specs), label)

    def on_event(kind, spec, rec):
        if kind == "invalid":
            bar.note(f"{rec['path']} is not a finished {what} ({rec['why']}): running it again")
            return
        bar.advance(("already done: " if kind == "skipped" else "") + message(spec, rec))

    try:
        with executor:
            records = run(specs, out, executor=executor, resume=args.resume, on_event=on_event)
    except JobError as exc:
        raise BadInput(str(exc)) from exc
    bar.finish()
    return records


def cmd_suite(args) -> int:
    from functools import partial

    from engine.experiment import ExperimentError
    from engine.suite import markdown_table, plan_suite, run_suite
    from scenes import get_scene
    from scenes.arch import INSTANCES
    from scenes.arch_published import PUBLISHED, SOURCE

    from .figures import suite_figure

    instances = {f"arch-{name}": inst.known for name, inst in INSTANCES.items()}
    _check_seed(args.seed)
    if args.falsify > MAX_FALSIFY:
        raise BadInput(f"--falsify {args.falsify} runs is beyond the limit of {MAX_FALSIFY:,}")
    try:
        specs = plan_suite(instances, args.only, seed=args.seed, n_falsify=args.falsify, verifier=_verifier_choice(args).to_json())
    except ExperimentError as exc:
        raise BadInput(str(exc)) from exc
    out, executor = _sweep_setup(args, len(specs))
    print(f"suite {args.suite}: {len(specs)} instances on {executor.describe()}, writing {out}/", file=sys.stderr)

    def message(spec, rec):
        suite_figure(rec, out / f"{spec.key}.png")
        return f"{rec['scene']}: {rec['verdict']} in {rec['time_s']:.2f} s"

    records = _run_jobs(args, executor, partial(run_suite, load_scene=get_scene, published=PUBLISHED, source=SOURCE), specs, out,
                        "instances", "instance", message)
    print(markdown_table(records, PUBLISHED, SOURCE), end="")
    print(f"wrote {out / 'suite.md'}, {out / 'suite.csv'}, {len(records)} instance files in {out / 'runs'} and their PNGs",
          file=sys.stderr)
    return EXIT_OK


def cmd_viz(args) -> int:
    if not 0 <= args.port <= 65535:
        raise BadInput(f"--port must be in 0..65535, got {args.port}")
    from .serve import BindError, check_bindable

    try:
        port = check_bindable(args.host, args.port)
    except BindError as exc:
        raise BadInput(str(exc)) from exc
    # a bad scene is bad input, before any server starts; a registered name is checked
    # against the catalog only, so that the URL comes before the engine is imported
    from scenes.catalog import REGISTRY, is_scene_file, unknown_scene

    load = None
    if args.load is not None:  # a result to open: checked whole first (the engine loads before the URL)
        args.scene, load = _viz_load(args.load, args.scene)
    args.scene = args.scene or "acc"
    if is_scene_file(args.scene):
        _scene(args.scene)
    elif args.scene not in REGISTRY:
        raise BadInput(unknown_scene(args.scene))
    from .serve import main as viewer_main  # (viser loads here)

    try:
        viewer_main(scene=args.scene, host=args.host, port=port, metric=args.metric, load=load)
    except Exception as exc:
        from engine.scene import SceneError  # (the engine loads after the URL is printed)

        if isinstance(exc, SceneError):  # a scene that loads but cannot be opened (nothing to learn with)
            raise BadInput(f"{args.scene}: {exc}") from exc
        raise
    return EXIT_OK


def _viz_load(path: str, scene_ref: str | None) -> tuple[str, tuple[str, bytes]]:
    """``vitl viz --load FILE``: the scene to open (``--scene``, else the one the file was learned on)
    and the file's name and bytes, once :meth:`engine.pipeline.LearnResult.from_json` reads it for
    that scene; anything else is bad input, said in one line naming the file."""
    from engine.pipeline import ResultError, LearnResult
    from scenes.catalog import REGISTRY, is_scene_file

    try:
        content = Path(path).read_bytes()
    except OSError as exc:
        raise BadInput(f"--load {path}: cannot read it ({exc.strerror or exc})") from exc
    try:
        doc = json.loads(content.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError, RecursionError) as exc:
        why = (f"not valid JSON: {exc.msg} (line {exc.lineno})" if isinstance(exc, json.JSONDecodeError)
               else "not a text file (a vitl result document is JSON)" if isinstance(exc, UnicodeDecodeError)
               else "nested too deeply to be a vitl result document")
        raise BadInput(f"--load {path}: {why}") from exc
    if not isinstance(doc, dict) or not isinstance(doc.get("scene"), str):
        raise BadInput(f"--load {path}: not a vitl result document (`vitl learn --out` or the viewer's Export JSON writes one)")
    if scene_ref is None:
        if doc["scene"] not in REGISTRY:
            raise BadInput(f"--load {path}: learned on scene {doc['scene']!r}, which is not registered: give its scene file with --scene")
        scene_ref = doc["scene"]
    elif not is_scene_file(scene_ref) and scene_ref not in REGISTRY:
        from scenes.catalog import unknown_scene

        raise BadInput(unknown_scene(scene_ref))
    try:
        LearnResult.from_json(doc, _scene(scene_ref), reverify=False)
    except ResultError as exc:
        raise BadInput(f"--load {path}: {exc}") from exc
    return scene_ref, (Path(path).name, content)


def cmd_convert(args) -> int:
    from engine.controllers import ControllerError
    from engine.formats import read_controller, write_controller

    _check_writable(args.out, args.force)
    _check_extension(args.out, args.to_format)
    try:
        ctrl = read_controller(args.input, args.from_format)
        fmt = write_controller(ctrl, args.out, args.to_format)
    except ControllerError as exc:
        raise BadInput(str(exc)) from exc
    except OSError as exc:
        raise BadInput(f"cannot write {args.out}: {exc.strerror}") from exc
    print(f"wrote {args.out} ({fmt.name}): {ctrl.describe()}")
    return EXIT_OK


def _check_extension(out: str, to_format: str | None) -> None:
    """Refuse ``--to FMT`` with an output name whose extension belongs to another format (it
    would be read back as that one)."""
    from engine.formats import FORMATS

    if to_format is None:
        return
    suffix = Path(out).suffix.lower()
    owner = next((f for f in FORMATS.values() if suffix in f.extensions), None)
    if owner is not None and owner.name != to_format:
        own = ", ".join(FORMATS[to_format].extensions)
        raise BadInput(f"{out} has the {owner.name} extension {suffix!r} but --to is {to_format}: name it {own}")


def _check_writable(path: str, force: bool = False) -> None:
    """Refuse an output file that cannot be written, before any work is done (and an
    existing one unless ``force``): by creating it and removing it again."""
    p = Path(path)
    if p.is_dir():
        raise BadInput(f"--out {path} is a folder; give a file name")
    parent = p.resolve().parent
    if not parent.is_dir():
        raise BadInput(f"cannot write {path}: folder {parent} does not exist")
    if p.exists():
        if not force:
            raise BadInput(f"--out {path} exists; add --force to overwrite it")
        if not os.access(p, os.W_OK):
            raise BadInput(f"cannot write {path}: permission denied")
        return
    try:
        with open(p, "x"):
            pass
        p.unlink()
    except OSError as exc:
        raise BadInput(f"cannot write {path}: {exc.strerror or exc}") from exc


# ---------------------------------------------------------------------- main


def _whole(text: str) -> int:
    """A whole number >= 1 (argparse's type: a bad one is one line, exit 2)."""
    if not re.fullmatch(r"\+?\d+", text.strip()) or int(text) < 1:
        raise argparse.ArgumentTypeError(f"must be a whole number >= 1, got {text!r}")
    if int(text) > 10**9:
        raise argparse.ArgumentTypeError(f"must be at most 1000000000, got {text!r}")
    return int(text)


def _cells(text: str) -> tuple[int, ...]:
    """``--split``: cell counts per state, comma-separated (``2,2,1,1``)."""
    parts = [p.strip() for p in text.split(",")]
    if not parts or any(not re.fullmatch(r"\+?\d+", p) or int(p) < 1 for p in parts):
        raise argparse.ArgumentTypeError(f"must be cell counts >= 1 per state, comma-separated (e.g. 2,2,1,1), got {text!r}")
    cells = tuple(int(p) for p in parts)
    total = 1
    for c in cells:
        total *= c
    if total > 1_000_000:
        raise argparse.ArgumentTypeError(f"asks for {total:,} cells; at most 1,000,000 (an adaptive split refines where needed)")
    return cells


def _seconds(text: str) -> float:
    """``--time-limit``: a number of seconds > 0."""
    if not _NUMBER.fullmatch(text.strip()) or not 0 < float(text) < float("inf"):
        raise argparse.ArgumentTypeError(f"must be a number of seconds > 0, got {text!r}")
    return float(text)


class _LazyChoices:
    """An option's choices, read from the engine when argparse first asks (a given value or
    ``--help``): ``vitl viz`` starts its server, and ``vitl --help`` answers, before the engine
    loads.  The option needs a ``metavar``: argparse would list the choices in it when the
    parser is built."""

    def __init__(self, names):
        self._names = names

    def __contains__(self, name) -> bool:
        return name in self._names()

    def __iter__(self):
        return iter(self._names())


def build_parser() -> argparse.ArgumentParser:
    def metric_names():
        from engine.metrics import METRICS

        return list(METRICS)

    def format_names():
        from engine.formats import FORMATS

        return list(FORMATS)

    METRIC_NAMES, FORMAT_NAMES = _LazyChoices(metric_names), _LazyChoices(format_names)

    def verifier_args(sp, strategy: str = "auto"):
        """The verifier's settings (engine.reach.strategy.VerifierChoice; checked there, after parsing)."""
        g = sp.add_argument_group("verifier settings")
        g.add_argument("--strategy", choices=["auto", "fixed"], default=None,
                       help=f"auto: search the settings (order, sub-steps, degree, time pieces, then splits of X_0) from the "
                            f"starting ones until one decides; fixed: the starting settings once (default: {strategy})")
        g.add_argument("--settings", default="scene", metavar="scene|auto|FILE",
                       help="the starting settings: the scene's tuned ones (scene, the default), the verifier's defaults (auto), "
                            "or a file with a 'settings' object (`vitl verify --json` writes one) to repeat a run exactly")
        g.add_argument("--order", type=_whole, metavar="K", help="Taylor order")
        g.add_argument("--substeps", type=_whole, metavar="S", help="integration sub-steps a control period")
        g.add_argument("--abstraction", choices=["layerwise", "bernstein"], help="network abstraction (default: layerwise)")
        g.add_argument("--degree", type=_whole, metavar="D", help="the network abstraction's polynomial degree")
        g.add_argument("--time-pieces", type=_whole, metavar="P", help="sets per sub-step's time interval")
        g.add_argument("--split", type=_cells, metavar="C1,C2,...", help="cells of X_0 per state, e.g. 2,2,1,1")
        g.add_argument("--budget", type=_whole, metavar="UNITS",
                       help="the search's work budget in control periods x cells verified (deterministic; default 128 x horizon)")
        g.add_argument("--time-limit", type=_seconds, metavar="SECONDS",
                       help="a wall-clock limit (none unless given: a verdict it cuts says so and may differ on another machine)")

    p = _Parser(prog="vitl", description="Verification-in-the-loop control learning.")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)

    sub.add_parser("scenes", help="list the registered scenes").set_defaults(func=cmd_scenes)

    def controller_args(sp):
        sp.add_argument("scene", help="scene name (see `vitl scenes`) or path to a scene .py file")
        sp.add_argument("--theta", help="controller parameters, comma-separated (the scene's template)")
        sp.add_argument("--controller", help="controller file: JSON ({'type': 'linear', 'K': ..., 'b': ...}) or a learn result, ONNX, .nnet, ...")
        sp.add_argument("--horizon", type=int, help="number of control periods (default: the scene's)")

    sp = sub.add_parser("learn", help="learn a controller (Algorithm 1), then search X_I (Algorithm 2)")
    sp.add_argument("scene", help="scene name or path to a scene .py file")
    sp.add_argument("--metric", choices=METRIC_NAMES, metavar="NAME", default=None, help="%(choices)s (default: the scene's)")
    sp.add_argument("--seed", type=int, default=0)
    sp.add_argument("--max-iter", type=int, default=None)
    sp.add_argument("--out", help="write the result JSON here")
    sp.add_argument("--force", action="store_true", help="overwrite --out if it exists")
    sp.add_argument("--quiet", action="store_true", help="no per-iteration lines")
    sp.add_argument("--train-layers", default=None, metavar="L",
                    help="learn only these layers of a network (e.g. 'last', 'all' or '2,3'; 1 is the input side); the rest "
                         "keep their weights (default: the scene's choice)")
    sp.add_argument("--biases-only", action="store_true",
                    help="learn only the biases (of the --train-layers, else of every layer); the weights stay as they are")
    sp.add_argument("--xi-depth", type=int, default=None, metavar="D",
                    help="rounds of the X_I search (Algorithm 2), 2^D cells at most (default: the scene's, 8)")
    sp.add_argument("--gradient", choices=("autodiff", "fd", "spsa"), default=None,
                    help="autodiff: reverse mode through the flowpipe (remainders frozen); fd: central differences along "
                         "p ~ U[-r, r]; spsa: along p = +-r (default: the scene's estimate, which learned in fewer iterations "
                         "than autodiff on ACC and the oscillator; the first line says which)")
    sp.add_argument("--from-scratch", action="store_true",
                    help="start from a random initialisation of the network template (seeded by --seed), not the scene's network")
    sp.add_argument("--template", default=None, metavar="SIZES",
                    help="with --from-scratch: the layer sizes, e.g. 4-32-32-1 (the scene's activations; default: the scene's "
                         "from-scratch template, else its own)")
    sp.add_argument("--init", choices=("random", "trim"), default=None,
                    help="with --from-scratch: random (U[+-1/sqrt(fan_in)]) or trim (the same, output biases at the plant's "
                         "equilibrium input at the goal's or safe set's centre); default: the scene's choice")
    verifier_args(sp, "fixed")
    sp.set_defaults(func=cmd_learn)

    sp = sub.add_parser("verify", help="verify a controller: exit 0 iff reach-avoid is proved")
    controller_args(sp)
    sp.add_argument("--json", action="store_true", help="print the flowpipe as one JSON object (schema: README)")
    sp.add_argument("--vertices", action=argparse.BooleanOptionalAction, default=None,
                    help="with --json: every set's vertex list too (default: for at most 4 states; above, a set has thousands)")
    sp.add_argument("--models", action="store_true", help="with --json: the Taylor models of every period's pieces too")
    sp.add_argument("--leaves", action="store_true",
                    help="with --json: a split's leaf cells too (each cell's box and verdict; default: their counts only)")
    sp.add_argument("--workers", type=int, default=1,
                    help="verify an adaptive split's cells on this many local processes (default 1: this process; the verdict is the same)")
    sp.add_argument("--scheduler", help="verify an adaptive split's cells on the Dask cluster whose scheduler is at this address (tcp://host:8786)")
    verifier_args(sp)
    sp.set_defaults(func=cmd_verify)

    sp = sub.add_parser("simulate", help="safe and goal rates of random simulations")
    controller_args(sp)
    sp.add_argument("--n", type=int, default=500)
    sp.add_argument("--seed", type=int, default=0)
    sp.add_argument("--json", action="store_true")
    sp.set_defaults(func=cmd_simulate)

    sp = sub.add_parser("viz", help="the browser viewer: watch learning live, tweak it, inspect X_I")
    sp.add_argument("--scene", default=None, help="scene name or path to a scene .py file (default: acc, or the --load file's)")
    sp.add_argument("--load", default=None, metavar="FILE", help="open a result document (`vitl learn --out`, Export JSON) in the viewer")
    sp.add_argument("--host", default="127.0.0.1", help="address to bind (default: loopback only)")
    sp.add_argument("--port", type=int, default=8080, help="port (default: %(default)s; the next free one when busy, 0: any)")
    sp.add_argument("--metric", choices=METRIC_NAMES, metavar="NAME", default=None, help="%(choices)s (default: the scene's)")
    sp.set_defaults(func=cmd_viz)

    sp = sub.add_parser("experiment", help="every method for every seed: the paper's table and figures")
    sp.add_argument("scene", help="scene name or path to a scene .py file")
    sp.add_argument("--seeds", type=int, default=5, help="seeds 0..N-1 (default 5)")
    sp.add_argument("--methods", default="ours-g,ours-w,ddpg,lqr", help="comma-separated: ours-g, ours-w, ddpg, lqr")
    sp.add_argument("--workers", type=int, default=os.cpu_count() or 1,
                    help="local worker processes (default: one per CPU; 1 runs everything in this process)")
    sp.add_argument("--scheduler", help="run on the Dask cluster whose scheduler is at this address (tcp://host:8786)")
    sp.add_argument("--out", default="experiment", help="output folder (default ./experiment)")
    sp.add_argument("--resume", action="store_true", help="keep the finished runs in --out and do the rest")
    sp.add_argument("--max-iter", type=int, default=None, help="learning iterations per run (default: the scene's)")
    sp.add_argument("--ddpg-episodes", type=int, default=None, help="DDPG episode budget (default: its own)")
    sp.add_argument("--simulations", type=int, default=500, help="simulations per run for the rates (default 500)")
    sp.set_defaults(func=cmd_experiment)

    sp = sub.add_parser("bench", help="benchmark tables: `vitl bench reachnn` (verdicts, in-process and process times, final boxes, POLAR-Express beside)")
    sp.add_argument("suite", choices=["reachnn"])
    sp.add_argument("--only", help="comma-separated cases or prefixes, e.g. b1,b6-relu (default: all 24)")
    sp.add_argument("--out", help="write reachnn.md, reachnn.csv and a record per case (runs/CASE.json) into this folder")
    sp.add_argument("--resume", action="store_true", help="keep the finished cases in --out and do the rest")
    sp.add_argument("--workers", type=int, default=1, help="local worker processes (default 1: this process; more share the cores the times are measured on)")
    sp.add_argument("--scheduler", help="run on the Dask cluster whose scheduler is at this address (tcp://host:8786)")
    verifier_args(sp)
    sp.set_defaults(func=cmd_bench)

    sp = sub.add_parser("suite", help="a benchmark suite: `vitl suite arch-comp` (falsify, then verify, every instance)")
    sp.add_argument("suite", choices=["arch-comp"])
    sp.add_argument("--only", help="comma-separated instances, e.g. tora,single-pendulum (default: all)")
    sp.add_argument("--workers", type=int, default=1,
                    help="local worker processes (default 1: this process): the instances that start as an adaptive split "
                         "run here with their cells on them, the others are their jobs")
    sp.add_argument("--scheduler", help="run on the Dask cluster whose scheduler is at this address (tcp://host:8786)")
    sp.add_argument("--out", default="suite", help="output folder (default ./suite)")
    sp.add_argument("--resume", action="store_true", help="keep the finished instances in --out and do the rest")
    sp.add_argument("--seed", type=int, default=0, help="seed of the falsification's samples")
    sp.add_argument("--falsify", type=int, default=256, help="simulated runs of the falsification (plus X_0's corners)")
    verifier_args(sp)
    sp.set_defaults(func=cmd_suite)

    sp = sub.add_parser("convert", help="convert a controller file between formats (JSON, ONNX, POLAR; .nnet read only)")
    sp.add_argument("input", help="controller file (format from its extension, else its first bytes)")
    sp.add_argument("out", help="file to write (format from its extension)")
    sp.add_argument("--from", dest="from_format", choices=FORMAT_NAMES, metavar="FORMAT", help="format of the input: %(choices)s")
    sp.add_argument("--to", dest="to_format", choices=FORMAT_NAMES, metavar="FORMAT", help="format to write: %(choices)s")
    sp.add_argument("--force", action="store_true", help="overwrite OUT if it exists")
    sp.set_defaults(func=cmd_convert)

    sp = sub.add_parser("lqr", help="the LQR baseline: controller, verdict and rates (nonlinear plants: linearised at the goal)")
    sp.add_argument("scene")
    sp.add_argument("--seed", type=int, default=0)
    sp.add_argument("--out", help="write the LQR controller JSON here")
    sp.add_argument("--force", action="store_true", help="overwrite --out if it exists")
    sp.add_argument("--xi-depth", type=int, default=None, metavar="D",
                    help="rounds of the X_I search, 2^D cells at most (default: the scene's, 8)")
    sp.set_defaults(func=cmd_lqr)
    return p


def _join_option_values(argv: list[str]) -> list[str]:
    """``--theta -1,2`` as ``--theta=-1,2``: argparse takes a value that starts with '-' for an option."""
    out, i = [], 0
    while i < len(argv):
        if argv[i] == "--theta" and i + 1 < len(argv) and argv[i + 1].startswith("-") and not argv[i + 1].startswith("--"):
            out.append(f"--theta={argv[i + 1]}")
            i += 2
        else:
            out.append(argv[i])
            i += 1
    return out


def main(argv: list[str] | None = None) -> int:
    hook = sys.unraisablehook
    previous = _sigterm_interrupts()  # first: SIGTERM stops every command as Ctrl-C does
    try:
        return _main(argv)
    except KeyboardInterrupt:  # one that landed outside the command (between the handlers)
        print("vitl: interrupted", file=sys.stderr)
        return 130
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)
            _TERMINATED.clear()
            sys.unraisablehook = hook  # not a wrapper more at every call of main in one process


def _main(argv: list[str] | None) -> int:
    try:  # the arguments first: --help and a mistyped option need none of the engine (nor numpy)
        args = build_parser().parse_args(_join_option_values(sys.argv[1:] if argv is None else list(argv)))
    except BadInput as exc:
        print(f"vitl: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    try:
        from engine.system import DynamicsError  # (the engine first: it limits BLAS threads before numpy loads)

        import numpy as np
    except ValueError as exc:  # the engine's environment settings (VITL_BLAS_THREADS)
        print(f"vitl: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT

    try:
        # non-finite numbers are handled where they arise (diverged runs, stopped flowpipes):
        # numpy's overflow warnings would only bury the one line that says so
        from engine.cancel import checks, reporting

        args.progress = progress = Progress()
        try:
            with np.errstate(all="ignore"), warnings.catch_warnings(), reporting(progress.report), checks(_raise_if_terminated):
                warnings.simplefilter("ignore", RuntimeWarning)
                code = args.func(args)
            _raise_if_terminated()  # a SIGTERM whose raise was swallowed: the command was stopped
            return code
        except SystemExit as exc:  # a scene's or controller's own code called sys.exit: never a success
            where = getattr(args, "scene", None) or getattr(args, "input", None) or "the command"
            raise BadInput(f"{where}: its code called sys.exit({exc.code!r}) during '{args.command}'") from None
        finally:
            progress.clear()
    except (BadInput, DynamicsError) as exc:
        print(f"vitl: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print("vitl: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        return EXIT_OK
    except Exception as exc:  # a bug: say so in one line; VITL_DEBUG=1 shows the traceback
        if os.environ.get("VITL_DEBUG"):
            raise
        print(f"vitl: internal error: {type(exc).__name__}: {exc} (set VITL_DEBUG=1 for a traceback)", file=sys.stderr)
        return EXIT_INTERNAL


if __name__ == "__main__":
    sys.exit(main())
