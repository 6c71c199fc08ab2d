"""``vitl``: headless learning, verification and simulation.

Exit status: 0 success (for ``verify``: reach-avoid proved), 1 not proved /
learning stopped without a proof, 2 bad input (one line on stderr, no traceback).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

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


def _parse_theta(text: str, size: int) -> np.ndarray:
    parts = [p for p in text.replace(" ", "").split(",") if p != ""]
    try:
        theta = np.array([float(p) for p in parts])
    except ValueError as exc:
        raise BadInput(f"--theta must be comma-separated numbers, got {text!r}") from exc
    if theta.size != size:
        raise BadInput(f"--theta needs {size} numbers for this scene's controller, got {theta.size}")
    if not np.all(np.isfinite(theta)):
        raise BadInput(f"--theta must be finite numbers, got {text!r}")
    return theta


def _controller(args, scene):
    from engine.controllers import ControllerError, load_controller

    if args.theta is None and args.controller is None and getattr(scene, "controller", None) is not None:
        return scene.controller  # the scene's shipped controller
    if (args.theta is None) == (args.controller is None):
        raise BadInput("give exactly one of --theta a,b,... or --controller FILE.json")
    try:
        if args.theta is not None:
            return scene.template.build(_parse_theta(args.theta, scene.template.size))
        ctrl = load_controller(args.controller)
    except ControllerError as exc:
        raise BadInput(str(exc)) from exc
    if ctrl.n != scene.problem.system.n or ctrl.m != scene.problem.system.m:
        raise BadInput(
            f"controller maps {ctrl.n} states to {ctrl.m} inputs; scene {scene.name!r} has "
            f"{scene.problem.system.n} states and {scene.problem.system.m} inputs"
        )
    return ctrl


def _problem(args, scene):
    if getattr(args, "horizon", None) is None:
        return scene.problem
    if args.horizon < 1:
        raise BadInput(f"--horizon must be at least 1, got {args.horizon}")
    return scene.problem.with_horizon(args.horizon)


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
    from engine.reach import verify

    import time

    t0 = time.perf_counter()
    res = verify(problem, ctrl, scene.verify_options)
    elapsed = time.perf_counter() - t0
    if args.json:
        print(json.dumps({**res.to_json(), "proved": res.proved, "violated": res.violated, "time_s": elapsed}))
    else:
        print(f"{res.verdict.kind}: {res.verdict.reason}")
    return EXIT_OK if res.proved else EXIT_NOT_PROVED


def cmd_bench(args) -> int:
    from vitl_viz.bench import markdown_table, run_reachnn, select_cases, write_tables

    try:
        cases = select_cases(args.only)
    except ValueError as exc:
        raise BadInput(str(exc)) from exc
    out = None
    if args.out:
        out = Path(args.out)
        if out.exists() and not out.is_dir():
            raise BadInput(f"--out {out} exists and is not a folder")
    rows = run_reachnn(cases, progress=sys.stderr)
    print(markdown_table(rows))
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        write_tables(rows, out)
        print(f"wrote {out / 'reachnn.md'} and {out / 'reachnn.csv'}", file=sys.stderr)
    return EXIT_OK


def cmd_simulate(args) -> int:
    scene = _scene(args.scene)
    ctrl = _controller(args, scene)
    problem = _problem(args, scene)
    if args.n < 1:
        raise BadInput(f"--n must be at least 1, got {args.n}")
    from engine.simulate import simulate

    res = simulate(problem, ctrl, n=args.n, seed=args.seed)
    if args.json:
        print(json.dumps(res.to_json()))
    else:
        print(f"{args.n} simulations, horizon {problem.horizon}: safe rate {_pct(res.safe_rate)}, goal rate {_pct(res.goal_rate)}")
    return EXIT_OK


def _summary_table(rows: list[tuple]) -> str:
    head = ("method", "iterations", "safe rate", "goal rate", "verified", "X_I fraction", "time")
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join("---" for _ in head) + "|"]
    lines += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join(lines)


def cmd_learn(args) -> int:
    scene = _scene(args.scene)
    if not scene.problem.classic:
        raise BadInput(f"scene {scene.name!r} has a {scene.problem.kind} property; learning handles reach-avoid and reach "
                       "properties only so far (verify it with `vitl verify`)")
    overrides = {"seed": args.seed}
    if args.max_iter is not None:
        if args.max_iter < 0:
            raise BadInput(f"--max-iter must be >= 0, got {args.max_iter}")
        overrides["max_iter"] = args.max_iter
    try:
        options = scene.learn_options(args.metric, **overrides)
    except (ValueError, TypeError) as exc:
        raise BadInput(str(exc)) from exc
    if args.out is not None:
        _check_writable(args.out)
    from engine.pipeline import run_learning

    quiet = args.quiet
    print(f"learning {scene.name} ({scene.title}) with the {options.metric} metric, seed {options.seed}, horizon {scene.problem.horizon}")

    def on_iteration(it):
        if not quiet:
            theta = ", ".join(f"{t:.4f}" for t in it.theta)
            print(f"iter {it.index:4d}  {_fmt_values(it.values)}  {it.verdict.kind:<11}  theta=[{theta}]  {1e3 * it.time_s:.1f} ms", flush=True)

    def on_partition(part):
        counts = ", ".join(f"{v} {k}" for k, v in sorted(part.counts().items()))
        print(f"X_I search: depth {part.depth}, {len(part.cells)} cells ({counts}), proved fraction {part.proved_fraction:.3f}", flush=True)

    result = run_learning(scene, options, on_iteration=on_iteration, on_partition=on_partition)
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
    if args.out is not None:
        Path(args.out).write_text(json.dumps(result.to_json(), indent=1))
        print(f"wrote {args.out}")
    return EXIT_OK if final.proved else EXIT_NOT_PROVED


def cmd_lqr(args) -> int:
    scene = _scene(args.scene)
    from engine.baselines.lqr import lqr_controller
    from engine.learn import search_initial_set
    from engine.reach import verify
    from engine.simulate import simulate

    ctrl = lqr_controller(scene.problem)
    res = verify(scene.problem, ctrl, scene.verify_options)
    sim = simulate(scene.problem, ctrl, n=500, seed=args.seed)
    part = search_initial_set(scene.problem, ctrl, scene.partition_options, scene.verify_options)
    print(f"controller: {ctrl.describe(scene.problem.system.state_names)}")
    print(f"{res.verdict.kind}: {res.verdict.reason}")
    print(_summary_table([("LQR", "-", _pct(sim.safe_rate), _pct(sim.goal_rate), res.verdict.kind, f"{part.proved_fraction:.3f}", "-")]))
    if args.out is not None:
        _check_writable(args.out)
        Path(args.out).write_text(json.dumps(ctrl.to_json()))
        print(f"wrote {args.out}")
    return EXIT_OK


class Progress:
    """A terminal progress bar on stderr (one line per event when stderr is not a terminal)."""

    def __init__(self, total: int, label: str, stream=None, width: int = 28):
        import time

        self.total, self.label, self.width = total, label, width
        self.stream = stream or sys.stderr
        self.count = 0
        self.t0 = time.perf_counter()
        self.tty = hasattr(self.stream, "isatty") and self.stream.isatty()

    def advance(self, message: str) -> None:
        import time

        self.count += 1
        filled = int(round(self.width * self.count / max(self.total, 1)))
        bar = "#" * filled + "-" * (self.width - filled)
        line = f"{self.label} [{bar}] {self.count}/{self.total}  {time.perf_counter() - self.t0:6.1f} s  {message}"
        if self.tty:
            self.stream.write("\r\x1b[2K" + line + ("\n" if self.count >= self.total else ""))
        else:
            self.stream.write(line + "\n")
        self.stream.flush()


def _run_message(rec: dict) -> str:
    its = "" if rec["iterations"] is None else f", {rec['iterations']} {'episodes' if rec['method'] == 'ddpg' else 'iterations'}"
    return f"{rec['method']} seed {rec['seed']}: {rec['verdict']}{its}, safe {_pct(rec['safe_rate'])}, goal {_pct(rec['goal_rate'])}"


def cmd_experiment(args) -> int:
    scene = _scene(args.scene)
    from engine.executors import make_executor
    from engine.experiment import Budget, ExperimentError, markdown_table, plan, run_sweep, summarize
    from scenes import get_scene

    from .figures import write_figures

    scene_ref = args.scene if scene.name == args.scene else str(Path(args.scene).resolve())
    try:
        budget = Budget(max_iter=args.max_iter, ddpg_episodes=args.ddpg_episodes, n_simulations=args.simulations)
        specs = plan(scene_ref, [m for m in args.methods.split(",") if m], args.seeds, budget)
    except ExperimentError as exc:
        raise BadInput(str(exc)) from exc
    if args.workers < 1:
        raise BadInput(f"--workers must be >= 1, got {args.workers}")
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise BadInput(f"--out {out} is a file, not a folder")
    try:
        executor = make_executor(min(args.workers, len(specs)), args.scheduler)
    except (ConnectionError, RuntimeError) as exc:
        raise BadInput(str(exc)) from exc
    print(f"experiment {scene.name}: {len(specs)} runs ({args.methods}; {args.seeds} seeds) on {executor.describe()}, writing {out}/")
    bar = Progress(len(specs), "runs")

    def on_event(kind, spec, rec):
        bar.advance(("already done: " if kind == "skipped" else "") + _run_message(rec))

    try:
        with executor:
            records = run_sweep(specs, out, get_scene, executor, resume=args.resume, on_event=on_event)
    except ExperimentError as exc:
        raise BadInput(str(exc)) from exc
    figures = write_figures(scene, records, out)
    print(markdown_table(summarize(records)), end="")
    print(f"wrote {out / 'results.md'}, {out / 'results.csv'}, {len(records)} run files in {out / 'runs'}, "
          + ", ".join(p.name for p in figures))
    return EXIT_OK


def cmd_suite(args) -> int:
    from engine.executors import make_executor
    from engine.experiment import ExperimentError
    from engine.suite import markdown_table, plan_suite, run_suite
    from scenes import get_scene
    from scenes.arch import INSTANCES

    from .figures import suite_figure

    instances = {f"arch-{name}": inst.known for name, inst in INSTANCES.items()}
    try:
        specs = plan_suite(instances, args.only, seed=args.seed, n_falsify=args.falsify)
    except ExperimentError as exc:
        raise BadInput(str(exc)) from exc
    if args.workers < 1:
        raise BadInput(f"--workers must be >= 1, got {args.workers}")
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise BadInput(f"--out {out} is a file, not a folder")
    try:
        executor = make_executor(min(args.workers, len(specs)), args.scheduler)
    except (ConnectionError, RuntimeError) as exc:
        raise BadInput(str(exc)) from exc
    print(f"suite {args.suite}: {len(specs)} instances on {executor.describe()}, writing {out}/", file=sys.stderr)
    bar = Progress(len(specs), "instances")

    def on_event(kind, spec, rec):
        suite_figure(rec, out / f"{spec.key}.png")
        bar.advance(("already done: " if kind == "skipped" else "") + f"{rec['scene']}: {rec['verdict']} in {rec['time_s']:.2f} s")

    try:
        with executor:
            records = run_suite(specs, out, get_scene, executor, resume=args.resume, on_event=on_event)
    except ExperimentError as exc:
        raise BadInput(str(exc)) from exc
    print(markdown_table(records), end="")
    print(f"wrote {out / 'suite.md'}, {out / 'suite.csv'}, {len(records)} instance files in {out / 'runs'} and their PNGs",
          file=sys.stderr)
    return EXIT_OK


def cmd_viz(args) -> int:
    _scene(args.scene)  # a bad scene is bad input, before any server starts
    if not 0 <= args.port <= 65535:
        raise BadInput(f"--port must be in 0..65535, got {args.port}")
    from .app import main as viewer_main

    viewer_main(scene=args.scene, host=args.host, port=args.port, metric=args.metric)
    return EXIT_OK


def cmd_convert(args) -> int:
    from engine.controllers import ControllerError
    from engine.formats import read_controller, write_controller

    _check_writable(args.out)
    try:
        ctrl = read_controller(args.input, args.from_format)
        fmt = write_controller(ctrl, args.out, args.to_format)
    except ControllerError as exc:
        raise BadInput(str(exc)) from exc
    except OSError as exc:
        raise BadInput(f"cannot write {args.out}: {exc.strerror}") from exc
    print(f"wrote {args.out} ({fmt.name}): {ctrl.describe()}")
    return EXIT_OK


def _check_writable(path: str) -> None:
    parent = Path(path).resolve().parent
    if not parent.is_dir():
        raise BadInput(f"cannot write {path}: folder {parent} does not exist")


# ---------------------------------------------------------------------- main


def build_parser() -> argparse.ArgumentParser:
    from engine.metrics import METRICS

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
    sp.add_argument("--metric", choices=list(METRICS), default=None)
    sp.add_argument("--seed", type=int, default=0)
    sp.add_argument("--max-iter", type=int, default=None)
    sp.add_argument("--out", help="write the result JSON here")
    sp.add_argument("--quiet", action="store_true", help="no per-iteration lines")
    sp.set_defaults(func=cmd_learn)

    sp = sub.add_parser("verify", help="verify a controller: exit 0 iff reach-avoid is proved")
    controller_args(sp)
    sp.add_argument("--json", action="store_true", help="print the flowpipe as one JSON object")
    sp.set_defaults(func=cmd_verify)

    sp = sub.add_parser("simulate", help="safe and goal rates of random simulations")
    controller_args(sp)
    sp.add_argument("--n", type=int, default=500)
    sp.add_argument("--seed", type=int, default=0)
    sp.add_argument("--json", action="store_true")
    sp.set_defaults(func=cmd_simulate)

    sp = sub.add_parser("viz", help="the browser viewer: watch learning live, tweak it, inspect X_I")
    sp.add_argument("--scene", default="acc")
    sp.add_argument("--host", default="127.0.0.1", help="address to bind (default: loopback only)")
    sp.add_argument("--port", type=int, default=8080)
    sp.add_argument("--metric", choices=list(METRICS), default=None)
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

    sp = sub.add_parser("bench", help="benchmark tables: `vitl bench reachnn` (verdicts, times, final boxes, POLAR-Express beside)")
    sp.add_argument("suite", choices=["reachnn"])
    sp.add_argument("--only", help="comma-separated cases or prefixes, e.g. b1,b6-relu (default: all 24)")
    sp.add_argument("--out", help="write reachnn.md and reachnn.csv into this folder")
    sp.set_defaults(func=cmd_bench)

    sp = sub.add_parser("suite", help="a benchmark suite: `vitl suite arch-comp` (falsify, then verify, every instance)")
    sp.add_argument("suite", choices=["arch-comp"])
    sp.add_argument("--only", help="comma-separated instances, e.g. tora,single-pendulum (default: all)")
    sp.add_argument("--workers", type=int, default=1, help="local worker processes (default 1: this process)")
    sp.add_argument("--scheduler", help="run on the Dask cluster whose scheduler is at this address (tcp://host:8786)")
    sp.add_argument("--out", default="suite", help="output folder (default ./suite)")
    sp.add_argument("--resume", action="store_true", help="keep the finished instances in --out and do the rest")
    sp.add_argument("--seed", type=int, default=0, help="seed of the falsification's samples")
    sp.add_argument("--falsify", type=int, default=256, help="simulated runs of the falsification (plus X_0's corners)")
    sp.set_defaults(func=cmd_suite)

    from engine.formats import FORMATS

    sp = sub.add_parser("convert", help="convert a controller file between formats (" + ", ".join(FORMATS) + ")")
    sp.add_argument("input", help="controller file (format from its extension, else its first bytes)")
    sp.add_argument("out", help="file to write (format from its extension)")
    sp.add_argument("--from", dest="from_format", choices=list(FORMATS), help="format of the input")
    sp.add_argument("--to", dest="to_format", choices=list(FORMATS), help="format to write")
    sp.set_defaults(func=cmd_convert)

    sp = sub.add_parser("lqr", help="the LQR baseline: controller, verdict and rates (nonlinear plants: linearised at the goal)")
    sp.add_argument("scene")
    sp.add_argument("--seed", type=int, default=0)
    sp.add_argument("--out", help="write the LQR controller JSON here")
    sp.set_defaults(func=cmd_lqr)
    return p


def main(argv: list[str] | None = None) -> int:
    try:
        args = build_parser().parse_args(argv)
        return args.func(args)
    except BadInput as exc:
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
