"""DDPG baseline: learning on ACC, the exported controller, the paper's rewards, options."""

import json
from dataclasses import replace

import numpy as np
import pytest

from engine.baselines.ddpg import (
    DDPGOptions,
    DDPGTask,
    evaluate_policy,
    generic_reward,
    make_actor,
    plant_step,
    train_ddpg,
)
from scenes.acc import reward as acc_reward
from scenes.oscillator import reward as oscillator_reward
from engine.controllers import MLPController, controller_from_json
from engine.reach import REACH_AVOID, UNKNOWN, UNSAFE, verify
from engine.sets import Box
from engine.simulate import first_entry, rollout, simulate

# 30 episodes of 100 steps, learning rates 3e-3 (the paper's 1e-3 needs several
# times the budget): 2,800 updates, about 5 s.  Checked on seeds 0-7: every one ends
# above 2,000 from initial actors that crash (about -19,700) or score 1,600.
FAST = dict(episodes=30, episode_steps=100, warmup=200, actor_lr=3e-3, critic_lr=3e-3, seed=2)


@pytest.fixture(scope="module")
def trained(acc):
    return train_ddpg(acc, DDPGOptions(**FAST))


@pytest.mark.slow  # 30 episodes of DDPG (~25 s idle): the second stage
def test_ddpg_learns_on_acc(acc, trained):
    opts = trained.options
    before = evaluate_policy(acc, make_actor(acc, opts), n_episodes=10, seed=7)
    after = evaluate_policy(acc, trained.controller, n_episodes=10, seed=7)
    assert after > before + 500
    assert after > 1000  # a run that crashes scores about -100 per step
    assert trained.episodes == 30 and len(trained.episode_rewards) == 30
    assert trained.steps == 3000
    assert trained.updates == 3000 - opts.warmup
    assert trained.u_bound == acc.ddpg.u_bound == 60.0 and trained.threshold == acc.ddpg.threshold == 1250.0
    assert not trained.converged  # the paper's criterion needs 100 episodes
    js = json.loads(json.dumps(trained.to_json()))
    assert js["controller"]["type"] == "mlp" and len(js["episode_rewards"]) == 30
    assert js["options"]["actor_hidden"] == [10]


def test_controller_equals_actor(trained):
    import torch

    ctrl, actor = trained.controller, trained.actor
    x = np.random.default_rng(0).uniform([100.0, 20.0], [170.0, 60.0], size=(200, 2))
    with torch.no_grad():
        ref = actor.u_bound * actor.normalized(torch.as_tensor(x)).numpy()
    np.testing.assert_allclose(ctrl(x), ref, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(actor(x), ref, rtol=0, atol=0)
    assert [a for _, _, a in ctrl.layers] == ["tanh", "tanh", "linear"]  # 10 hidden, tanh, scale
    assert ctrl.layers[0][0].shape == (10, 2)
    np.testing.assert_array_equal(ctrl.layers[-1][0], [[60.0]])
    assert np.all(np.abs(ctrl(x)) < 60.0)
    again = controller_from_json(ctrl.to_json())
    assert isinstance(again, MLPController)
    np.testing.assert_array_equal(again(x), ctrl(x))


def test_trained_controller_verifies_and_simulates(acc, trained):
    """The real verifier and simulator judge the DDPG actor: its flowpipe holds every simulated
    state (dense in time), the verdict agrees with the simulations, and a counterexample is real."""
    res = verify(acc.problem, trained.controller, acc.verify_options)  # full 120-step horizon
    fp = res.flowpipe
    sim = simulate(acc.problem, trained.controller, n=40, seed=0)
    traj = sim.trajectories
    S = traj.substeps
    assert 1 <= fp.horizon <= acc.problem.horizon  # the Taylor-model sets may stop early (too wide)
    for k in range(fp.horizon):
        pts = traj.states[:, k * S : (k + 1) * S + 1].reshape(-1, 2)
        assert fp.time_interval_sets[k].contains_points(pts, tol=1e-6).all(), k
    assert fp.time_point_sets[-1].contains_points(traj.samples[:, fp.horizon], tol=1e-6).all()
    if res.verdict.kind == REACH_AVOID:
        assert sim.safe_rate == 1.0 and sim.goal_rate == 1.0
    elif res.verdict.kind == UNSAFE:
        x0 = res.verdict.counterexample
        assert acc.problem.x0.contains_points(x0[None])[0]
        assert first_entry(acc.problem, trained.controller, x0[None], acc.problem.horizon) is not None
    else:
        assert res.verdict.kind == UNKNOWN and res.verdict.reason
    # the rates are what the recorded trajectories show
    assert sim.safe_rate == float(np.mean(~acc.problem.unsafe.contains_points(traj.states).any(axis=1)))


def test_paper_rewards():
    x = np.array([[150.0, 40.0], [140.0, 45.0], [121.0, 30.0], [120.0, 40.0], [100.0, 60.0]])
    np.testing.assert_allclose(acc_reward(x), [20.0, 13.75, 5.25, -100.0, -100.0])
    assert acc_reward(np.array([150.0, 40.0])) == 20.0  # a single state
    y = np.array([[0.0, 0.0], [0.1, -0.2], [-0.5, 0.5], [-0.27, 0.3], [-0.3, 0.35]])
    np.testing.assert_allclose(oscillator_reward(y), [5.0, 2.0, -5.0, -50.0, -50.0])
    from scenes import get_scene

    assert (get_scene("acc").ddpg.threshold, get_scene("oscillator").ddpg.threshold) == (1250.0, 750.0)
    assert get_scene("acc").ddpg.penalty == -100.0 and get_scene("oscillator").ddpg.penalty == -50.0


def test_generic_reward_and_threshold():
    from scenes import get_scene

    sc = get_scene("oscillator")
    problem = replace(sc.problem, goal=Box([0.0, -1.0], [0.2, 1.0]))  # centre (0.1, 0), widths (0.2, 2)
    r = generic_reward(problem)
    np.testing.assert_allclose(r(np.array([[0.1, 0.0], [0.3, 0.0], [0.1, 2.0], [-0.27, 0.3]])),
                               [0.0, -1.0, -1.0, -50.0])
    opts = DDPGOptions()
    plain, acc_task = get_scene("reachnn1").ddpg or DDPGTask(), get_scene("acc").ddpg
    assert opts.resolved_threshold(plain) is None and opts.resolved_threshold(acc_task) == 1250.0
    assert opts.resolved_u_bound(plain) == 1.0 and opts.resolved_u_bound(get_scene("oscillator").ddpg) == 1.0
    assert DDPGOptions(threshold=None).resolved_threshold(acc_task) is None
    assert DDPGOptions(u_bound=5.0).resolved_u_bound(acc_task) == 5.0
    with pytest.raises(ValueError, match="penalty"):
        DDPGTask(penalty=1.0)


@pytest.mark.parametrize(
    "bad",
    [
        dict(actor_hidden=()),
        dict(actor_hidden=(10, 0)),
        dict(critic_hidden=(64.5,)),
        dict(actor_activation="linear"),
        dict(episodes=0),
        dict(episode_steps=-1),
        dict(batch=128, buffer=100),
        dict(gamma=1.0),
        dict(tau=0.0),
        dict(actor_lr=0.0),
        dict(critic_lr=float("nan")),
        dict(noise=-0.1),
        dict(warmup=-1),
        dict(u_bound=0.0),
        dict(threshold="paper"),
        dict(reward_scale=-1.0),
        dict(seed=True),
        dict(updates_per_step=0),
    ],
)
def test_options_are_validated(bad):
    with pytest.raises(ValueError):
        DDPGOptions(**bad)


def test_options_replace():
    assert DDPGOptions().replace(episodes=5).episodes == 5
    assert DDPGOptions(actor_hidden=[8, 8]).actor_hidden == (8, 8)
    with pytest.raises(TypeError):
        DDPGOptions().replace(episode=5)


def test_deterministic_under_seed(acc):
    opts = DDPGOptions(episodes=3, episode_steps=40, warmup=30, batch=16, seed=5)
    seen = []
    a = train_ddpg(acc, opts, progress=lambda ep, mean: seen.append(ep))
    b = train_ddpg(acc, opts)
    assert seen == [1, 2, 3]
    assert a.updates == b.updates == 90 and a.episode_rewards == b.episode_rewards
    for (W1, b1, _), (W2, b2, _) in zip(a.controller.layers, b.controller.layers):
        np.testing.assert_array_equal(W1, W2)
        np.testing.assert_array_equal(b1, b2)
    c = train_ddpg(acc, opts.replace(seed=6))
    assert c.episode_rewards != a.episode_rewards
    x = np.random.default_rng(1).uniform([122.0, 48.0], [124.0, 52.0], size=(8, 2))
    assert evaluate_policy(acc, a, 4, seed=3) == evaluate_policy(acc, a.controller, 4, seed=3)
    np.testing.assert_array_equal(make_actor(acc, opts)(x), make_actor(acc, opts)(x))


def test_threshold_stops_training(acc):
    # A bare problem (generic reward, no paper threshold) whose goal holds every state.
    problem = replace(acc.problem, goal=Box([-1e5, -1e5], [1e5, 1e5]))
    res = train_ddpg(problem, DDPGOptions(episodes=10, episode_steps=10, warmup=5, batch=4,
                                          threshold=-1e9, window=2, seed=0))
    assert res.converged and res.episodes == 2 and res.scene is None


def test_plant_step_matches_simulator(acc):
    from scenes import get_scene

    osc = get_scene("oscillator")
    for problem in (acc.problem, osc.problem):
        ctrl = make_actor(problem, DDPGOptions(u_bound=2.0)).to_controller()
        x0 = problem.x0.sample(5, seed=0)
        ref = rollout(problem.system, ctrl, x0, 10, substeps=1).samples
        step, x = plant_step(problem.system, substeps=8), x0
        for k in range(10):
            x = step(x, ctrl(x))
            np.testing.assert_allclose(x, ref[:, k + 1], rtol=1e-7, atol=1e-7)
