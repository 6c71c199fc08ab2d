"""Scenes: a reach-avoid problem with its controller template and tuned defaults.

A scene is a small declarative module (docs/design.md, "Scenes") that defines
``make_scene() -> Scene``.  A scene owns what is particular to it: its learning
defaults, its verifier settings, where learning starts (``initial_theta``), how it is
learned (:meth:`Scene.make_learner`, which a hybrid scene overrides) and its
baselines' settings (``ddpg``).  :func:`load_scene_file` loads a user's scene file
with errors that name the file and the problem.
"""

from __future__ import annotations

import importlib.util
import sys
import traceback
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .learn import Learner, LearnOptions, PartitionOptions
from .problem import ReachAvoidProblem
from .reach import AffineReachOptions, ReachOptions

__all__ = ["Scene", "SceneError", "ScratchDefaults", "INITS", "load_scene_file"]


class SceneError(ValueError):
    """A scene could not be found or loaded."""


INITS = ("random", "trim")
"""How :meth:`Scene.from_scratch` initialises a network (:class:`ScratchDefaults`, ``init``)."""


@dataclass(frozen=True)
class ScratchDefaults:
    """How a scene is learned from scratch (``vitl learn SCENE --from-scratch``, :meth:`Scene.from_scratch`).

    template: the layer sizes (``"4-16-1"``) when none is given; None: the scene's template.
    init: ``"random"``: every weight and bias from ``U[-1/sqrt(fan_in), 1/sqrt(fan_in)]``;
        ``"trim"``: the same, then the output layer's biases set to the plant's equilibrium input
        ``u*`` at the target state ``x*`` (``f(x*, u*) = 0`` by least squares,
        :func:`engine.baselines.lqr.linearise`; ``x*`` the centre of the goal, else of the safe set,
        else of X_0), so that the random network starts near the input that holds the plant still
        rather than near 0 (TORA's ``x4' = u - 10``).  Both use the problem only.
    learn: metric name -> the :class:`LearnOptions` of learning from scratch (in place of the
        scene's ``learn_defaults``, which are a repair's).
    verify: the verifier of the learning iterations (``Scene.learn_verify_options``): cheaper
        settings than the scene's own, whose proof alone ends learning.  None: the scene's.
    """

    template: str | None = None
    init: str = "random"
    learn: dict = field(default_factory=dict)
    verify: object | None = None

    def __post_init__(self):
        if self.init not in INITS:
            raise ValueError(f"init must be one of {', '.join(INITS)}, got {self.init!r}")


@dataclass(frozen=True)
class Scene:
    """Everything ``vitl`` needs to learn and verify one benchmark.

    ``learn_defaults`` maps a metric name to the scene's tuned :class:`LearnOptions`.
    ``initial_theta``: where learning starts (e.g. a shipped network's weights); None
    draws ``U[0, 1]^d`` from the seed (the paper's initialisation).
    ``ddpg``: the DDPG baseline's reward, threshold and output bound for this scene
    (:class:`engine.baselines.ddpg.DDPGTask`); None: the generic reward.
    ``controller``, when set, is the scene's shipped controller: what ``vitl verify``
    checks when it is given none.
    ``projection``: the pair of state indices a viewer and figures show first.
    ``verify_options``: the verifier ``vitl verify`` starts from (its tuned settings, the tightest
    sets for the cost) and the one whose proof ends learning.
    ``template_spec``: set on a scene made by :meth:`from_scratch` (its layer sizes, e.g.
    ``"4-32-32-1"``): learning starts from a random initialisation of that template, not from
    a shipped network; ``init`` says how it was drawn (:data:`INITS`).
    ``scratch``: how :meth:`from_scratch` learns this scene (:class:`ScratchDefaults`).
    ``learn_verify_options``: the verifier of the learning iterations when it is not
    ``verify_options`` (:class:`engine.learn.Learner`'s ``screen_options``: cheaper, or one that
    learns in fewer iterations, the oscillator's global Bernstein abstraction); None: the same
    (:attr:`learning_verifier`).
    """

    name: str
    title: str
    problem: ReachAvoidProblem
    template: object
    learn_defaults: dict[str, LearnOptions] = field(default_factory=dict)
    verify_options: ReachOptions = AffineReachOptions()
    partition_options: PartitionOptions = PartitionOptions()
    description: str = ""
    default_metric: str = "geometric"
    initial_theta: tuple[float, ...] | None = None
    ddpg: object | None = None
    controller: object | None = None
    projection: tuple[int, int] = (0, 1)
    template_spec: str | None = None
    init: str | None = None
    scratch: ScratchDefaults = ScratchDefaults()
    learn_verify_options: ReachOptions | None = None

    def __post_init__(self):
        n = self.problem.system.n
        i, j = self.projection
        if not (0 <= i < n and 0 <= j < n and i != j):
            raise SceneError(f"scene {self.name!r}: projection must be two different states in 0..{n - 1}, got {self.projection}")
        if self.template.n != self.problem.system.n:
            raise SceneError(
                f"scene {self.name!r}: controller template takes {self.template.n} states, "
                f"the plant has {self.problem.system.n}"
            )
        if self.initial_theta is not None:
            theta = np.asarray(self.initial_theta, dtype=float).reshape(-1)
            if theta.size != self.template.size or not np.all(np.isfinite(theta)):
                raise SceneError(
                    f"scene {self.name!r}: initial_theta must be {self.template.size} finite numbers, got {theta.size}"
                )
            object.__setattr__(self, "initial_theta", tuple(theta.tolist()))

    @property
    def learning_verifier(self) -> ReachOptions:
        """What learning verifies with at each iteration (and its X_I search): ``learn_verify_options``,
        else ``verify_options``."""
        return self.verify_options if self.learn_verify_options is None else self.learn_verify_options

    @property
    def repairs_shipped(self) -> bool:
        """Learning starts from the scene's own network weights (``initial_theta`` of a network
        template, not one learned from scratch): a learned θ is a repair of that network, and a
        result's ``repair`` entry (:func:`engine.repair.repair_report`) says how far it moved."""
        return self.initial_theta is not None and hasattr(self.template, "layer_slices") and self.template_spec is None

    def why_not_learnable(self, problem: ReachAvoidProblem | None = None) -> str | None:
        """Why learning this scene (or ``problem``, e.g. another horizon) is pointless, in one sentence
        said before any of it is done; None when it can be learned.  The CLI's ``learn`` refuses such
        a scene and the viewer turns *Start* off with this sentence (one check for both):

        * X_0 a box of zero volume (a coordinate fixed, as arch-quad's six velocities): the X_I
          search measures the proved part of X_0's volume, and learning's metrics with it;
        * X_0 inside the unsafe set: every run starts unsafe.
        """
        from .sets import Box, contains

        p = problem or self.problem
        if isinstance(p.x0, Box) and not p.x0.volume > 0:
            names = p.system.state_names
            flat = [names[k] for k in np.flatnonzero(~(p.x0.hi > p.x0.lo))]
            return (f"X_0 is flat (zero volume), of zero width in {', '.join(flat)}: the X_I search measures the proved "
                    "part of its volume; give X_0 a positive width in every state")
        if p.unsafe is not None and contains(p.unsafe, p.x0):
            return "X_0 lies inside the unsafe set X_u: every run starts unsafe, and no controller can help"
        return None

    def make_learner(self, options: LearnOptions, verify_options: ReachOptions | None = None, problem: ReachAvoidProblem | None = None):
        """The stepper that learns this scene: Algorithm 1 (:class:`engine.learn.Learner`) from ``initial_theta``.

        ``problem`` replaces the scene's (e.g. another horizon), ``verify_options`` its verifier
        settings.  The stepper has ``step()``, ``done``, ``theta``, ``options``,
        ``verify_options`` and ``report()``; a scene learned another way overrides this.
        """
        return Learner(
            problem or self.problem,
            self.template,
            options,
            theta0=self.initial_theta,
            # the iterations screened by learn_verify_options where the scene has one, the proof the
            # scene's verifier's; a verifier given here (the viewer's, a command's flags) does both
            verify_options=verify_options or self.verify_options,
            screen_options=self.learn_verify_options if verify_options is None else None,
        )

    def from_scratch(self, template: str | None = None, seed: int = 0, init: str | None = None) -> "Scene":
        """This scene learned from a random initialisation instead of its shipped network.

        ``template``: layer sizes ``"n-h1-...-m"`` (e.g. ``"4-32-32-1"``) of a network with the
        scene's hidden and output activations and biases; None: the scene's ``scratch.template``,
        else its own template.  The weights and biases of a layer with ``fan_in`` inputs are drawn
        from ``U[-1/sqrt(fan_in), 1/sqrt(fan_in)]`` (torch's default for a linear layer) with
        ``seed``; ``init="trim"`` then sets the output biases to the plant's equilibrium input
        (:class:`ScratchDefaults`; None: the scene's ``scratch.init``).  The scene's
        ``scratch.learn`` and ``scratch.verify`` become its learning defaults and learning verifier.
        A ``ValueError`` (one line) where the scene has no network template, or where the sizes
        do not fit the plant's states and inputs.
        """
        from dataclasses import replace

        from .controllers import MLPTemplate

        base = self.template
        if not isinstance(base, MLPTemplate):
            raise ValueError(
                f"scene {self.name!r} has no network template to learn from scratch (its controller template is {type(base).__name__})"
            )
        init = self.scratch.init if init is None else init
        if init not in INITS:
            raise ValueError(f"init must be one of {', '.join(INITS)}, got {init!r}")
        sizes = base.sizes
        template = self.scratch.template if template is None else template
        if template is not None:
            parts = str(template).split("-")
            if len(parts) < 2 or not all(p.strip().isdigit() and int(p) >= 1 for p in parts):
                raise ValueError(f"a template is layer sizes joined by '-', each >= 1 (e.g. 4-32-32-1), got {template!r}")
            sizes = tuple(int(p) for p in parts)
        n, m = self.problem.system.n, self.problem.system.m
        if sizes[0] != n or sizes[-1] != m:
            raise ValueError(
                f"template {'-'.join(map(str, sizes))} maps {sizes[0]} inputs to {sizes[-1]} outputs; "
                f"scene {self.name!r}'s plant has {n} states and {m} inputs"
            )
        hidden, out = base.activations[0], base.activations[-1]
        tpl = MLPTemplate(sizes=sizes, activations=(hidden,) * (len(sizes) - 2) + (out,), bias=base.bias)
        rng = np.random.default_rng(seed)
        theta = []
        for i, o in zip(sizes[:-1], sizes[1:]):
            bound = 1.0 / np.sqrt(i)
            theta.append(rng.uniform(-bound, bound, o * i + (o if tpl.bias else 0)))
        theta = np.concatenate(theta)
        if init == "trim":
            if not tpl.bias:
                raise ValueError("init 'trim' sets the output layer's biases, and this template has none")
            theta[tpl.bias_slices()[-1]] = self.trim_input()
        return replace(self, template=tpl, initial_theta=tuple(theta.tolist()), controller=None,
                       template_spec="-".join(map(str, sizes)), init=init,
                       learn_defaults=dict(self.scratch.learn) or self.learn_defaults,
                       learn_verify_options=self.learn_verify_options if self.scratch.verify is None else self.scratch.verify)

    def trim_input(self) -> np.ndarray:
        """The plant's equilibrium input ``u*`` at the target state ``x*`` (the centre of the goal, else of
        the safe set, else of X_0): ``f(x*, u*) = 0`` by least squares (:func:`engine.baselines.lqr.linearise`)."""
        from .baselines.lqr import linearise

        p = self.problem
        region = next((r for r in (p.goal, p.safe) if r is not None and r.bounded), p.x0)
        lo, hi = region.bounds()
        return linearise(p.system, 0.5 * (lo + hi))[2]

    def learn_options(self, metric: str | None = None, **overrides) -> LearnOptions:
        """The scene's defaults for ``metric`` with ``overrides`` applied (unknown keys rejected)."""
        metric = metric or self.default_metric
        base = self.learn_defaults.get(metric, LearnOptions(metric=metric))
        return base.replace(metric=metric, **overrides)


def load_scene_file(path: str | Path) -> Scene:
    """Import a scene module from ``path`` and call its ``make_scene()``."""
    p = Path(path)
    if not p.is_file():
        raise SceneError(f"scene file {p} does not exist")
    mod_name = f"vitl_user_scene_{abs(hash(str(p.resolve())))}"
    spec = importlib.util.spec_from_file_location(mod_name, p)
    if spec is None or spec.loader is None:
        raise SceneError(f"scene file {p} is not a Python module")
    module = importlib.util.module_from_spec(spec)
    try:
        sys.modules[mod_name] = module
        spec.loader.exec_module(module)
    except SyntaxError as exc:  # the line is the user's, not the loader's
        raise SceneError(f"scene file {p}, line {exc.lineno}: SyntaxError: {exc.msg}") from exc
    except _USER_STOPS as exc:  # the user's code: report, never crash, never exit (with a success status)
        raise SceneError(f"scene file {p}{_user_line(p, exc)} failed to load: {_what(exc)}") from exc
    make = getattr(module, "make_scene", None)
    if not callable(make):
        raise SceneError(f"scene file {p} defines no make_scene() function")
    try:
        scene = make()
    except _USER_STOPS as exc:
        raise SceneError(f"scene file {p}{_user_line(p, exc)}: make_scene() failed: {_what(exc)}") from exc
    if not isinstance(scene, Scene):
        raise SceneError(f"scene file {p}: make_scene() returned {type(scene).__name__}, not a Scene")
    _check_dynamics(p, scene)
    return scene


_USER_STOPS = (Exception, SystemExit, KeyboardInterrupt)
"""What a scene file's code may raise: an error, or ``sys.exit`` / ``KeyboardInterrupt`` of its own."""


def _what(exc: BaseException) -> str:
    if isinstance(exc, SystemExit):
        return f"it called sys.exit({exc.code!r})"
    return f"{type(exc).__name__}: {exc}"


def _user_line(path: Path, exc: BaseException) -> str:
    """``, line N`` of the deepest frame of ``exc`` in the scene file (empty when there is none)."""
    home = str(path.resolve())
    frames = [f for f in traceback.extract_tb(exc.__traceback__) if str(Path(f.filename).resolve()) == home]
    return f", line {frames[-1].lineno}" if frames else ""


def _check_dynamics(path: Path, scene: Scene) -> None:
    """Evaluate the dynamics once on floats, at the centre of X_0 with zero control, so that a
    function that raises or returns the wrong number of derivatives is reported at load time."""
    import numpy as np

    from .system import DynamicsError

    system = scene.problem.system
    lo, hi = scene.problem.x0.bounds()
    try:
        system.f((0.5 * (lo + hi))[None, :], np.zeros((1, system.m)))
    except DynamicsError as exc:
        raise SceneError(f"scene file {path}: {exc}") from exc
