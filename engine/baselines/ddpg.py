"""DDPG: the paper's reinforcement-learning baseline (appendix), for any scene.

Deep deterministic policy gradient (Lillicrap et al.) learns an actor
``u = u_bound tanh(net(x))`` and a critic ``Q(x, u)`` from transitions of the plant
under zero-order hold: one step is one control period with ``u`` held constant.
The critic regresses on ``r + gamma Q'(x', mu'(x'))`` over minibatches of a replay
buffer, the actor ascends ``Q(x, mu(x))``, and the target networks ``Q', mu'`` follow
by Polyak averaging (``tau``).  Exploration: uniform random actions for ``warmup``
steps, then Gaussian noise on the actor's output.

The paper's settings (appendix): episodes of 200 steps from a random state of X_0;
training has converged when the mean return over the last 100 episodes reaches a
threshold and the last episode ends in the goal.  The ACC actor has one hidden layer
of 10 neurons.  A scene states its reward, penalty, threshold and output bound as a
:class:`DDPGTask` (``Scene.ddpg``; the paper's ACC and oscillator rewards are in
``scenes/acc.py`` and ``scenes/oscillator.py``); a scene without one gets
:func:`generic_reward` and no threshold (only the episode budget stops it).

Implementation choices that the paper leaves open, all documented in
:class:`DDPGOptions`: states enter both networks normalised by the window of X_0
and the goal (folded into the first layer of the exported controller, which stays
exactly the actor), the critic learns from rewards divided by ``|penalty|``, and a
state that blows up ends the episode charging the penalty for every step left.

The trained actor is exported as an :class:`~engine.controllers.MLPController`
(hidden layers, a tanh layer, and a linear ``u_bound`` scale layer), so the
verifiers and :func:`engine.simulate.simulate` take it like any other controller.
"""

from __future__ import annotations

import copy
import math
import time
from dataclasses import dataclass, fields, replace
from typing import Callable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..controllers import MLPController
from ..problem import ReachAvoidProblem
from ..sets import Box
from ..system import FLOAT_OPS, System

Array = NDArray[np.float64]

__all__ = [
    "DDPGTask",
    "generic_reward",
    "reward_for",
    "plant_step",
    "DDPGOptions",
    "DDPGActor",
    "DDPGResult",
    "make_actor",
    "train_ddpg",
    "evaluate_policy",
]


# --------------------------------------------------------------------------- what a scene says


GENERIC_PENALTY = -50.0


@dataclass(frozen=True)
class DDPGTask:
    """A scene's DDPG settings (``Scene.ddpg``); the paper's ACC and oscillator ones live in their scenes.

    reward: ``reward(x_next)`` vectorised over leading axes; None: :func:`generic_reward`.
    penalty: the reward in X_u (what a blown-up state is charged per step left).
    threshold: the convergence threshold on the mean return of the last episodes
        (paper: 1250 for ACC, 750 for the oscillator); None: only the budget stops training.
    u_bound: the actor's output bound, ``u = u_bound tanh(.)``.
    """

    reward: Callable[[ArrayLike], Array] | None = None
    penalty: float = GENERIC_PENALTY
    threshold: float | None = None
    u_bound: float = 1.0

    def __post_init__(self):
        if not (_is_real(self.penalty) and self.penalty < 0):
            raise ValueError(f"penalty must be a finite number < 0, got {self.penalty!r}")
        if self.threshold is not None and not _is_real(self.threshold):
            raise ValueError(f"threshold must be a finite number or None, got {self.threshold!r}")
        if not (_is_real(self.u_bound) and self.u_bound > 0):
            raise ValueError(f"u_bound must be a finite number > 0, got {self.u_bound!r}")


def generic_reward(problem: ReachAvoidProblem) -> Callable[[ArrayLike], Array]:
    """Reward for a scene without its own: ``-50`` in X_u, else ``-|(x - c) / w|``.

    ``c`` is the centre of the goal's bounding box and ``w`` its widths, so the
    reward is the Euclidean distance to the goal centre in units of the goal's size
    (0 at the centre, about -0.5 on the goal's faces), negated.
    """
    lo, hi = problem.goal.bounds()
    c = 0.5 * (lo + hi)
    w = np.maximum(hi - lo, 1e-12 * (1.0 + np.abs(c)))
    unsafe = problem.unsafe

    def reward(x_next: ArrayLike) -> Array:
        x = np.asarray(x_next, dtype=float)
        return np.where(unsafe.contains_points(x), GENERIC_PENALTY, -np.linalg.norm((x - c) / w, axis=-1))

    return reward


def reward_for(task: DDPGTask, problem: ReachAvoidProblem) -> tuple[Callable[[ArrayLike], Array], float]:
    """``(reward, penalty)`` of ``task``: its own reward, else :func:`generic_reward`."""
    if task.reward is not None:
        return task.reward, task.penalty
    return generic_reward(problem), GENERIC_PENALTY


# --------------------------------------------------------------------------- the plant as an environment


def plant_step(system: System, substeps: int = 4) -> Callable[[Array, Array], Array]:
    """``step(x, u)``: the state one period later with ``u`` held, vectorised over rows.

    Affine plants: the exact zero-order-hold flow ``Phi x + Gamma (B u + c)``; otherwise
    classical RK4 with ``substeps`` fixed steps on ``system.dynamics`` (float ops).
    """
    if system.affine is not None:
        form = system.affine
        Phi, Gam = form.flow_matrices(system.period)

        def exact(x: Array, u: Array) -> Array:
            return x @ Phi.T + (u @ form.B.T + form.c) @ Gam.T

        return exact
    h = system.period / substeps
    f = system.dynamics

    def rk4(x: Array, u: Array) -> Array:
        with np.errstate(over="ignore", invalid="ignore"):
            for _ in range(substeps):
                k1 = f(x, u, FLOAT_OPS)
                k2 = f(x + 0.5 * h * k1, u, FLOAT_OPS)
                k3 = f(x + 0.5 * h * k2, u, FLOAT_OPS)
                k4 = f(x + h * k3, u, FLOAT_OPS)
                x = x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        return x

    return rk4


def _sample_set(s, rng: np.random.Generator, k: int) -> Array:
    """``k`` uniform random points of a Box or Polytope (rejection from its bounding box)."""
    lo, hi = s.bounds()
    if isinstance(s, Box):
        return rng.uniform(lo, hi, size=(k, lo.size))
    out = np.empty((0, lo.size))
    while len(out) < k:
        pts = rng.uniform(lo, hi, size=(4 * k + 16, lo.size))
        out = np.vstack([out, pts[s.contains_points(pts)]])
    return out[:k]


def _window(problem: ReachAvoidProblem) -> tuple[Array, Array]:
    """Centre and half-widths of the bounding box of X_0 and the goal (input normalisation)."""
    lo0, hi0 = problem.x0.bounds()
    log, hig = problem.goal.bounds()
    lo, hi = np.minimum(lo0, log), np.maximum(hi0, hig)
    c = 0.5 * (lo + hi)
    return c, np.maximum(0.5 * (hi - lo), 1e-9 * (1.0 + np.abs(c)))


# --------------------------------------------------------------------------- options


_AUTO = "auto"
_HIDDEN_ACTIVATIONS = ("tanh", "relu", "sigmoid")


@dataclass(frozen=True)
class DDPGOptions:
    """Hyper-parameters of DDPG.

    actor_hidden, critic_hidden: hidden layer widths (the paper's ACC actor: one layer
        of 10); actor_activation: the actor's hidden activation (the critic uses ReLU).
    episodes: the episode budget; episode_steps: periods per episode (paper: 200).
    batch, buffer: minibatch size and replay-buffer capacity.
    gamma: discount; tau: Polyak factor of the target networks.
    actor_lr, critic_lr: Adam step sizes.
    noise: standard deviation of the Gaussian exploration noise, as a fraction of
        ``u_bound`` (actions are clipped to ``[-u_bound, u_bound]``).
    warmup: environment steps with uniform random actions before learning starts.
    updates_per_step: gradient updates per environment step after the warm-up.
    u_bound: the actor's output bound, ``u = u_bound tanh(.)``; None: the scene's
        (:attr:`DDPGTask.u_bound`).
    threshold: stop once the mean return of the last ``window`` episodes reaches it and
        the last episode ends in the goal; ``"auto"``: the scene's
        (:attr:`DDPGTask.threshold`); None: run the whole budget.
    reward_scale: the critic learns from ``reward * reward_scale`` (returns are reported
        unscaled); None: ``1 / |penalty|``, which keeps Q near 1-10.
    normalize: feed both networks ``(x - c) / w`` for the window of X_0 and the goal.
    substeps: RK4 steps per period for non-affine plants.
    blowup: a state with a non-finite entry or one beyond this magnitude ends the
        episode; that step is charged ``penalty`` for each step left in the episode.
    seed: seeds the networks (torch) and the environment, noise and minibatches (numpy).
    """

    actor_hidden: tuple[int, ...] = (10,)
    critic_hidden: tuple[int, ...] = (64, 64)
    actor_activation: str = "tanh"
    episodes: int = 2000
    episode_steps: int = 200
    batch: int = 64
    buffer: int = 100_000
    gamma: float = 0.99
    tau: float = 0.005
    actor_lr: float = 1e-3
    critic_lr: float = 1e-3
    noise: float = 0.1
    warmup: int = 1000
    updates_per_step: int = 1
    u_bound: float | None = None
    threshold: float | str | None = _AUTO
    window: int = 100
    reward_scale: float | None = None
    normalize: bool = True
    substeps: int = 4
    blowup: float = 1e6
    seed: int = 0

    def __post_init__(self):
        for name in ("actor_hidden", "critic_hidden"):
            v = getattr(self, name)
            if isinstance(v, (int, np.integer)) and not isinstance(v, bool):
                v = (v,)
            try:
                v = tuple(v)
            except TypeError:
                raise ValueError(f"{name} must be a sequence of layer widths, got {v!r}") from None
            if not v or not all(_is_int(k) and k >= 1 for k in v):
                raise ValueError(f"{name} must be one or more positive integer widths, got {v!r}")
            object.__setattr__(self, name, tuple(int(k) for k in v))
        if self.actor_activation not in _HIDDEN_ACTIVATIONS:
            raise ValueError(
                f"actor_activation must be one of {', '.join(_HIDDEN_ACTIVATIONS)}, got {self.actor_activation!r}"
            )
        for name in ("episodes", "episode_steps", "batch", "buffer", "updates_per_step", "window", "substeps"):
            v = getattr(self, name)
            if not (_is_int(v) and v >= 1):
                raise ValueError(f"{name} must be an integer >= 1, got {v!r}")
        if not (_is_int(self.warmup) and self.warmup >= 0):
            raise ValueError(f"warmup must be an integer >= 0, got {self.warmup!r}")
        if not (_is_int(self.seed) and self.seed >= 0):
            raise ValueError(f"seed must be an integer >= 0, got {self.seed!r}")
        if self.batch > self.buffer:
            raise ValueError(f"batch ({self.batch}) cannot exceed the buffer capacity ({self.buffer})")
        if not (_is_real(self.gamma) and 0.0 <= self.gamma < 1.0):
            raise ValueError(f"gamma must be in [0, 1), got {self.gamma!r}")
        if not (_is_real(self.tau) and 0.0 < self.tau <= 1.0):
            raise ValueError(f"tau must be in (0, 1], got {self.tau!r}")
        for name in ("actor_lr", "critic_lr", "blowup"):
            v = getattr(self, name)
            if not (_is_real(v) and v > 0):
                raise ValueError(f"{name} must be a finite number > 0, got {v!r}")
        if not (_is_real(self.noise) and self.noise >= 0):
            raise ValueError(f"noise must be a finite number >= 0, got {self.noise!r}")
        for name in ("u_bound", "reward_scale"):
            v = getattr(self, name)
            if v is not None and not (_is_real(v) and v > 0):
                raise ValueError(f"{name} must be a finite number > 0 or None, got {v!r}")
        t = self.threshold
        if not (t is None or t == _AUTO or _is_real(t)):
            raise ValueError(f"threshold must be a finite number, 'auto' or None, got {t!r}")
        if not isinstance(self.normalize, bool):
            raise ValueError(f"normalize must be True or False, got {self.normalize!r}")

    def replace(self, **changes) -> "DDPGOptions":
        """A copy with ``changes``; unknown names are rejected."""
        unknown = set(changes) - {f.name for f in fields(self)}
        if unknown:
            raise TypeError(f"unknown DDPG option(s): {', '.join(sorted(unknown))}")
        return replace(self, **changes)

    def resolved_u_bound(self, task: DDPGTask) -> float:
        return float(self.u_bound) if self.u_bound is not None else float(task.u_bound)

    def resolved_threshold(self, task: DDPGTask) -> float | None:
        if self.threshold == _AUTO:
            return task.threshold
        return None if self.threshold is None else float(self.threshold)


def _is_int(v) -> bool:
    return isinstance(v, (int, np.integer)) and not isinstance(v, bool)


def _is_real(v) -> bool:
    return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool) and math.isfinite(v)


# --------------------------------------------------------------------------- networks


def _torch():
    import torch

    return torch


def _mlp(sizes, activation: str, out_activation: str | None):
    torch = _torch()
    act = {"tanh": torch.nn.Tanh, "relu": torch.nn.ReLU, "sigmoid": torch.nn.Sigmoid}
    mods = []
    for k, (i, o) in enumerate(zip(sizes[:-1], sizes[1:])):
        mods.append(torch.nn.Linear(i, o))
        last = k == len(sizes) - 2
        if not last:
            mods.append(act[activation]())
        elif out_activation is not None:
            mods.append(act[out_activation]())
    return torch.nn.Sequential(*mods).double()


class DDPGActor:
    """The actor ``u = u_bound tanh(net((x - c) / w))`` (a torch module inside, float64).

    Called on a numpy array of states (..., n) it returns numpy inputs (..., m), like a
    controller; :meth:`normalized` is the torch map to ``[-1, 1]^m`` used in training.
    """

    def __init__(self, n: int, m: int, hidden: tuple[int, ...], activation: str, u_bound: float,
                 centre: Array, scale: Array):
        torch = _torch()
        self.n, self.m = n, m
        self.u_bound = float(u_bound)
        self.activation = activation
        self.net = _mlp((n, *hidden, m), activation, "tanh")
        self.centre = np.asarray(centre, dtype=float)
        self.scale = np.asarray(scale, dtype=float)
        self._c = torch.as_tensor(self.centre)
        self._w = torch.as_tensor(self.scale)

    def normalized(self, x):
        """``tanh(net((x - c) / w))`` for a torch tensor of states."""
        return self.net((x - self._c) / self._w)

    def __call__(self, x: ArrayLike) -> Array:
        torch = _torch()
        with torch.no_grad():
            a = self.normalized(torch.as_tensor(np.asarray(x, dtype=float)))
        return self.u_bound * a.numpy()

    def parameters(self):
        return self.net.parameters()

    def to_controller(self) -> MLPController:
        """The same map as an MLPController: normalisation folded into layer 1, a ``u_bound`` scale layer last."""
        layers = list(MLPController.from_torch(self.net).layers)
        W, b, act = layers[0]
        layers[0] = (W / self.scale, b - W @ (self.centre / self.scale), act)
        layers.append((self.u_bound * np.eye(self.m), np.zeros(self.m), "linear"))
        return MLPController(layers)


def make_actor(scene, options: DDPGOptions | None = None) -> DDPGActor:
    """The untrained actor :func:`train_ddpg` starts from for this scene, options and seed."""
    options = options or DDPGOptions()
    name, problem, task = _resolve(scene)
    torch = _torch()
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(options.seed)
        return _new_actor(task, problem, options)


def _new_actor(task: DDPGTask, problem, options) -> DDPGActor:
    n, m = problem.system.n, problem.system.m
    c, w = _window(problem) if options.normalize else (np.zeros(n), np.ones(n))
    return DDPGActor(n, m, options.actor_hidden, options.actor_activation, options.resolved_u_bound(task), c, w)


def _resolve(scene) -> tuple[str | None, ReachAvoidProblem, DDPGTask]:
    """Name, problem and DDPG settings of a :class:`engine.scene.Scene` (or of a bare problem)."""
    from ..scene import Scene

    if isinstance(scene, ReachAvoidProblem):
        return None, scene, DDPGTask()
    if not isinstance(scene, Scene):
        raise TypeError(f"expected a Scene or a ReachAvoidProblem, got {type(scene).__name__}")
    return scene.name, scene.problem, scene.ddpg or DDPGTask()


# --------------------------------------------------------------------------- result


@dataclass(frozen=True, eq=False)
class DDPGResult:
    """A DDPG run: the trained actor as a controller and the learning curve.

    episode_rewards: the undiscounted return of each training episode (exploring policy).
    updates: gradient updates (one critic and one actor step each); steps: plant steps.
    """

    controller: MLPController
    episodes: int
    updates: int
    steps: int
    episode_rewards: list[float]
    converged: bool
    time_s: float
    scene: str | None
    u_bound: float
    threshold: float | None
    options: DDPGOptions
    actor: DDPGActor | None = None

    def to_json(self) -> dict:
        return {
            "method": "ddpg",
            "scene": self.scene,
            "controller": self.controller.to_json(),
            "episodes": self.episodes,
            "updates": self.updates,
            "steps": self.steps,
            "episode_rewards": [float(r) for r in self.episode_rewards],
            "converged": self.converged,
            "threshold": self.threshold,
            "u_bound": self.u_bound,
            "time_s": self.time_s,
            "options": {f.name: _jsonable(getattr(self.options, f.name)) for f in fields(self.options)},
        }


def _jsonable(v):
    return list(v) if isinstance(v, tuple) else v


# --------------------------------------------------------------------------- training


def _adam(params, lr: float):
    """Adam, fused where this torch build has it on the CPU (about 20% faster on these tiny nets)."""
    torch = _torch()
    params = list(params)
    try:
        return torch.optim.Adam(params, lr=lr, fused=True)
    except (RuntimeError, TypeError, ValueError):
        return torch.optim.Adam(params, lr=lr)


class _Replay:
    """Ring buffer of transitions ``(x, a, r, x', done)`` (numpy, float64)."""

    def __init__(self, capacity: int, n: int, m: int):
        self.x = np.empty((capacity, n))
        self.a = np.empty((capacity, m))
        self.r = np.empty((capacity, 1))
        self.x2 = np.empty((capacity, n))
        self.d = np.empty((capacity, 1))
        self.capacity, self.size, self.head = capacity, 0, 0

    def add(self, x, a, r, x2, done) -> None:
        i = self.head
        self.x[i], self.a[i], self.r[i, 0], self.x2[i], self.d[i, 0] = x, a, r, x2, float(done)
        self.head = (i + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)

    def sample(self, rng: np.random.Generator, k: int):
        i = rng.integers(0, self.size, size=k)
        return self.x[i], self.a[i], self.r[i], self.x2[i], self.d[i]


def _step_env(step, reward, penalty, blowup, x, u, steps_left):
    """One period from ``x`` (rows) under ``u``: ``(x', r, blown)``; blown rows keep ``x``."""
    x2 = step(x, u)
    blown = ~np.all(np.isfinite(x2) & (np.abs(x2) <= blowup), axis=-1)
    x2 = np.where(blown[..., None], x, x2)
    r = np.where(blown, penalty * steps_left, reward(x2))
    return x2, r, blown


def train_ddpg(
    scene,
    options: DDPGOptions | None = None,
    progress: Callable[[int, float], object] | None = None,
) -> DDPGResult:
    """Train a DDPG actor for ``scene`` (a Scene, or a bare ReachAvoidProblem: generic reward).

    ``progress(episode, mean_reward)`` is called after every episode with the mean
    return of the last ``window`` episodes.  Deterministic under ``options.seed``.
    """
    torch = _torch()
    options = options or DDPGOptions()
    name, problem, task = _resolve(scene)
    reward, penalty = reward_for(task, problem)
    threshold = options.resolved_threshold(task)
    scale = options.reward_scale if options.reward_scale is not None else 1.0 / abs(penalty)
    system = problem.system
    n, m = system.n, system.m
    step = plant_step(system, options.substeps)
    rng = np.random.default_rng(options.seed)
    threads = torch.get_num_threads()
    t0 = time.perf_counter()
    try:
        torch.set_num_threads(1)
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(options.seed)
            actor = _new_actor(task, problem, options)
            u_bound = actor.u_bound
            critic = _mlp((n + m, *options.critic_hidden, 1), "relu", None)
            actor_t, critic_t = copy.deepcopy(actor.net), copy.deepcopy(critic)
            for p in (*actor_t.parameters(), *critic_t.parameters()):
                p.requires_grad_(False)
            a_opt = _adam(actor.parameters(), options.actor_lr)
            c_opt = _adam(critic.parameters(), options.critic_lr)
            params = [*actor.net.parameters(), *critic.parameters()]
            targets = [*actor_t.parameters(), *critic_t.parameters()]
            c_t, w_t = actor._c, actor._w
            buf = _Replay(options.buffer, n, m)
            gamma, tau = options.gamma, options.tau

            def update() -> None:
                x, a, r, x2, d = (torch.from_numpy(v) for v in buf.sample(rng, options.batch))
                xn, x2n = (x - c_t) / w_t, (x2 - c_t) / w_t
                with torch.no_grad():
                    q2 = critic_t(torch.cat([x2n, actor_t(x2n)], dim=1))
                    target = scale * r + gamma * (1.0 - d) * q2
                c_loss = torch.nn.functional.mse_loss(critic(torch.cat([xn, a], dim=1)), target)
                c_opt.zero_grad(set_to_none=True)
                c_loss.backward()
                c_opt.step()
                a_loss = -critic(torch.cat([xn, actor.net(xn)], dim=1)).mean()
                a_opt.zero_grad(set_to_none=True)
                a_loss.backward()
                a_opt.step()
                with torch.no_grad():
                    torch._foreach_lerp_(targets, params, tau)

            rewards: list[float] = []
            steps = updates = 0
            converged = False
            for ep in range(options.episodes):
                x = _sample_set(problem.x0, rng, 1)[0]
                ret = 0.0
                for t in range(options.episode_steps):
                    if steps < options.warmup:
                        a = rng.uniform(-1.0, 1.0, size=m)
                    else:
                        with torch.no_grad():
                            a = actor.normalized(torch.from_numpy(x)).numpy()
                        a = np.clip(a + options.noise * rng.standard_normal(m), -1.0, 1.0)
                    x2, r, blown = _step_env(step, reward, penalty, options.blowup, x, u_bound * a,
                                             options.episode_steps - t)
                    r, blown = float(r), bool(blown)
                    buf.add(x, a, r, x2, blown)
                    ret += r
                    steps += 1
                    if steps > options.warmup and buf.size >= options.batch:
                        for _ in range(options.updates_per_step):
                            update()
                            updates += 1
                    x = x2
                    if blown:
                        break
                rewards.append(ret)
                mean = float(np.mean(rewards[-options.window:]))
                if progress is not None:
                    progress(ep + 1, mean)
                if (threshold is not None and len(rewards) >= options.window and mean >= threshold
                        and not blown and bool(problem.goal.contains_points(x))):
                    converged = True
                    break
    finally:
        torch.set_num_threads(threads)
    return DDPGResult(
        controller=actor.to_controller(),
        episodes=len(rewards),
        updates=updates,
        steps=steps,
        episode_rewards=rewards,
        converged=converged,
        time_s=time.perf_counter() - t0,
        scene=name,
        u_bound=u_bound,
        threshold=threshold,
        options=options,
        actor=actor,
    )


def evaluate_policy(
    scene,
    policy,
    n_episodes: int = 10,
    seed: int = 0,
    episode_steps: int = 200,
    substeps: int = 4,
    blowup: float = 1e6,
) -> float:
    """Mean return of the deterministic ``policy`` over ``n_episodes`` episodes.

    ``policy`` maps states (N, n) to inputs (N, m): a controller, a :class:`DDPGActor`
    or a :class:`DDPGResult`.  Initial states are uniform on X_0, drawn from
    ``seed`` (the same states for the same seed); rewards and blow-up as in training.
    """
    if isinstance(policy, DDPGResult):
        policy = policy.controller
    if n_episodes < 1 or episode_steps < 1:
        raise ValueError("need at least one episode of at least one step")
    _, problem, task = _resolve(scene)
    reward, penalty = reward_for(task, problem)
    step = plant_step(problem.system, substeps)
    x = _sample_set(problem.x0, np.random.default_rng(seed), n_episodes)
    alive = np.ones(n_episodes, dtype=bool)
    total = np.zeros(n_episodes)
    for t in range(episode_steps):
        u = np.asarray(policy(x), dtype=float).reshape(n_episodes, -1)
        x, r, blown = _step_env(step, reward, penalty, blowup, x, u, episode_steps - t)
        total += np.where(alive, r, 0.0)
        alive &= ~blown
        if not alive.any():
            break
    return float(total.mean())
