"""Train the network controller shipped with the ReachNN benchmark #1 scene.

    python scripts/train_reachnn1.py [--out scenes/reachnn1_controller.json]

Plant: x1' = x2, x2' = u x2^2 - x1 (ReachNN benchmark #1), control period 0.2 s,
35 periods, X_0 = [0.8, 0.9] x [0.5, 0.6], goal [0, 0.2] x [0.05, 0.3].
Network: 2-8-1, tanh hidden layer, linear output, with biases.  Training: the
closed loop is rolled out in torch (zero-order hold, 4 RK4 sub-steps a period)
from a batch of initial states drawn from X_0, and Adam minimises the mean squared
distance of the states over the last 10 periods to the goal's centre plus a small
weight penalty (a smooth controller is easier to verify).  Seeded: the same
command writes the same weights.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from engine.controllers import MLPController  # noqa: E402

PERIOD, HORIZON, SUB = 0.2, 35, 4
X0_LO, X0_HI = np.array([0.8, 0.5]), np.array([0.9, 0.6])
GOAL_CENTRE = np.array([0.1, 0.175])


def f(x, u):
    return torch.stack([x[:, 1], u[:, 0] * x[:, 1] ** 2 - x[:, 0]], dim=1)


def rollout(net, x):
    states = [x]
    h = PERIOD / SUB
    for _ in range(HORIZON):
        u = net(x)
        for _ in range(SUB):
            k1 = f(x, u)
            k2 = f(x + 0.5 * h * k1, u)
            k3 = f(x + 0.5 * h * k2, u)
            k4 = f(x + h * k3, u)
            x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        states.append(x)
    return torch.stack(states, dim=1)  # (N, H+1, 2)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default=str(Path(__file__).resolve().parents[1] / "scenes" / "reachnn1_controller.json"))
    ap.add_argument("--steps", type=int, default=400)
    args = ap.parse_args()
    torch.manual_seed(0)
    net = torch.nn.Sequential(torch.nn.Linear(2, 8), torch.nn.Tanh(), torch.nn.Linear(8, 1)).double()
    opt = torch.optim.Adam(net.parameters(), lr=0.02)
    rng = np.random.default_rng(0)
    goal = torch.as_tensor(GOAL_CENTRE)
    for step in range(args.steps):
        x0 = torch.as_tensor(X0_LO + rng.random((64, 2)) * (X0_HI - X0_LO))
        traj = rollout(net, x0)
        loss = ((traj[:, -10:, :] - goal) ** 2).sum(-1).mean()
        loss = loss + 1e-4 * sum((p**2).sum() for p in net.parameters())
        opt.zero_grad()
        loss.backward()
        opt.step()
        if step % 100 == 0 or step == args.steps - 1:
            print(f"step {step:4d}  loss {loss.item():.5f}")
    ctrl = MLPController.from_torch(net)
    doc = ctrl.to_json()
    doc["note"] = (
        "2-8-1 tanh/linear network for ReachNN benchmark #1, trained by scripts/train_reachnn1.py "
        f"({args.steps} Adam steps, seed 0, rollouts from X_0 towards the goal's centre)."
    )
    Path(args.out).write_text(json.dumps(doc, indent=1))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
