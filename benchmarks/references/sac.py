"""A plain-PyTorch SAC update: the floor that the library's SAC update is timed against.

:class:`PlainSAC` holds a tanh-Gaussian actor, twin Q networks stored as stacked weights ``[2, in, out]``
(one ``baddbmm`` per layer evaluates both), and for SAC v1 a state-value network. Its :meth:`PlainSAC.update`
is the math of a TorchRL ``SACLoss`` update at a fixed temperature ``alpha``, written as one function on plain
tensors: the actor, Q (and value) losses summed, one backward, one fused Adam step over every parameter, then
a Polyak step of the target network (``tau``).

- ``version=2``: the Q target is ``r + gamma (1 - d) (min_k Q'_k(s', a') - alpha log pi(a' | s'))`` with
  ``a' ~ pi(s')`` and ``Q'`` the target copy of the twin Qs.
- ``version=1`` (the authors' SAC, derived from MAX's): the Q target is ``r + gamma (1 - d) V'(s')`` with ``V'``
  the target copy of the value network, which regresses on ``min_k Q_k(s, a~) - alpha log pi(a~ | s)``.

The actor's loss reads the Q networks without their gradient. No gradient clipping, no regulariser.

Use it from another script::

    from references.sac import PlainSAC, random_batch
    agent = PlainSAC(17, 6, hidden=64, version=2)
    agent.update(*random_batch(256, 17, 6))

Run alone: ``python benchmarks/references/sac.py [--hidden 64] [--batch 256] [--version 2]`` prints the
median milliseconds of one update.
"""

from __future__ import annotations

import argparse
import math
import statistics
import time

import torch
from torch import nn
from torch.nn import functional as F

LOG_SQRT_2PI = 0.5 * math.log(2 * math.pi)


def mlp(inputs: int, hidden: int, outputs: int) -> nn.Sequential:
    """Two ReLU hidden layers of ``hidden`` units."""
    return nn.Sequential(nn.Linear(inputs, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU(), nn.Linear(hidden, outputs))


class TwinQ(nn.Module):
    """Two Q networks with stacked weights: ``weights[l]`` is ``[2, in, out]``, ``biases[l]`` ``[2, 1, out]``.

    Each member's weight is initialised as ``nn.Linear`` initialises its own (Kaiming-uniform, ``a = sqrt(5)``,
    on the ``[out, in]`` view); the biases start at zero.
    """

    def __init__(self, inputs: int, hidden: int):
        super().__init__()
        sizes = [(inputs, hidden), (hidden, hidden), (hidden, 1)]
        self.weights = nn.ParameterList()
        self.biases = nn.ParameterList()
        for fan_in, fan_out in sizes:
            w = torch.empty(2, fan_in, fan_out)
            for member in w:
                nn.init.kaiming_uniform_(member.T, a=math.sqrt(5))
            self.weights.append(nn.Parameter(w))
            self.biases.append(nn.Parameter(torch.zeros(2, 1, fan_out)))

    @staticmethod
    def evaluate(weights, biases, observation, action):
        """``[2, B]``: both Q values of each ``(s, a)``, with the given weights (the live ones, detached or the target's)."""
        h = torch.cat([observation, action], -1).expand(2, *observation.shape[:-1], -1)
        last = len(weights) - 1
        for layer, (w, b) in enumerate(zip(weights, biases)):
            h = torch.baddbmm(b, h, w)
            if layer < last:
                h = torch.relu(h)
        return h.squeeze(-1)

    def forward(self, observation, action):
        return self.evaluate(list(self.weights), list(self.biases), observation, action)


class PlainSAC(nn.Module):
    """SAC at a fixed temperature on plain tensors; see the module's docstring for the math."""

    def __init__(self, obs_dim: int, act_dim: int, *, hidden: int = 64, version: int = 2, alpha: float = 0.2,
                 gamma: float = 0.99, tau: float = 0.005, lr: float = 3e-4):
        super().__init__()
        if version not in (1, 2):
            raise ValueError(f"version must be 1 or 2, not {version!r}")
        self.version, self.alpha, self.gamma, self.tau = version, alpha, gamma, tau
        self.actor = mlp(obs_dim, hidden, 2 * act_dim)
        self.q = TwinQ(obs_dim + act_dim, hidden)
        self.value = mlp(obs_dim, hidden, 1) if version == 1 else None
        self.target: list[torch.Tensor] = []
        self.sync_targets()
        self.optimizer = torch.optim.Adam(self.parameters(), lr=lr, fused=True)

    def _target_source(self) -> list[nn.Parameter]:
        """The live parameters the target follows: the value network's (v1) or the twin Qs' (v2)."""
        if self.version == 1:
            return list(self.value.parameters())
        return [*self.q.weights, *self.q.biases]

    def _apply(self, fn, *args, **kwargs):
        # ``.to(device)`` and friends move the target copies with the parameters.
        super()._apply(fn, *args, **kwargs)
        self.target = [fn(t) for t in self.target]
        return self

    def sync_targets(self) -> None:
        """Sets the target network to a copy of its live network."""
        self.target = [p.detach().clone() for p in self._target_source()]

    def policy(self, observation):
        """A reparameterised draw of the tanh-Gaussian actor (torch's global generator) and its log-density."""
        loc, raw_scale = self.actor(observation).chunk(2, -1)
        scale = F.softplus(raw_scale) + 1e-4
        eps = torch.randn_like(loc)
        u = loc + scale * eps
        log_prob = (-0.5 * eps.square() - scale.log() - LOG_SQRT_2PI).sum(-1)
        # log(1 - tanh(u)^2), written so that it stays finite for large |u|.
        log_prob = log_prob - (2.0 * (math.log(2.0) - u - F.softplus(-2.0 * u))).sum(-1)
        return torch.tanh(u), log_prob

    def _target_v(self, observation):
        w1, b1, w2, b2, w3, b3 = self.target
        h = torch.relu(F.linear(observation, w1, b1))
        h = torch.relu(F.linear(h, w2, b2))
        return F.linear(h, w3, b3).squeeze(-1)

    def _q_target(self, reward, next_observation, done):
        with torch.no_grad():
            if self.version == 1:
                next_value = self._target_v(next_observation)
            else:
                next_action, next_log_prob = self.policy(next_observation)
                half = len(self.target) // 2
                next_q = TwinQ.evaluate(self.target[:half], self.target[half:], next_observation, next_action)
                next_value = next_q.min(0).values - self.alpha * next_log_prob
            return reward + self.gamma * (1.0 - done) * next_value

    def update(self, observation, action, reward, next_observation, done) -> torch.Tensor:
        """One gradient step on a batch (``reward`` and ``done`` are ``[B]``); returns the summed loss (detached, no sync)."""
        new_action, log_prob = self.policy(observation)
        frozen_w = [w.detach() for w in self.q.weights]
        frozen_b = [b.detach() for b in self.q.biases]
        q_new = TwinQ.evaluate(frozen_w, frozen_b, observation, new_action).min(0).values
        target = self._q_target(reward, next_observation, done)
        q_loss = 0.5 * (self.q(observation, action) - target).square().mean(-1).sum()
        actor_loss = (self.alpha * log_prob - q_new).mean()
        loss = q_loss + actor_loss
        if self.version == 1:
            soft_value = (q_new - self.alpha * log_prob).detach()
            loss = loss + 0.5 * (self.value(observation).squeeze(-1) - soft_value).square().mean()
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.optimizer.step()
        with torch.no_grad():
            torch._foreach_lerp_(self.target, [p.detach() for p in self._target_source()], self.tau)
        return loss.detach()


def random_batch(n: int, obs_dim: int, act_dim: int, *, generator=None):
    """A batch of ``n`` random transitions: ``(s, a, r, s', done)``, actions in ``[-1, 1]``, no episode ends."""
    return (torch.randn(n, obs_dim, generator=generator), torch.rand(n, act_dim, generator=generator) * 2 - 1,
            torch.randn(n, generator=generator), torch.randn(n, obs_dim, generator=generator), torch.zeros(n))


def median_ms(fn, *, calls: int, rounds: int = 7, warmup: int = 5) -> float:
    """The median over ``rounds`` of the milliseconds per call of ``fn()``, after ``warmup`` calls."""
    for _ in range(warmup):
        fn()
    per_round = []
    for _ in range(rounds):
        start = time.perf_counter()
        for _ in range(calls):
            fn()
        per_round.append((time.perf_counter() - start) / calls * 1e3)
    return statistics.median(per_round)


def main() -> None:
    parser = argparse.ArgumentParser(description="Times one plain-PyTorch SAC update.")
    parser.add_argument("--hidden", type=int, default=64)
    parser.add_argument("--batch", type=int, default=256)
    parser.add_argument("--version", type=int, default=2, choices=(1, 2))
    args = parser.parse_args()
    torch.manual_seed(0)
    agent = PlainSAC(17, 6, hidden=args.hidden, version=args.version)
    data = random_batch(args.batch, 17, 6)
    ms = median_ms(lambda: agent.update(*data), calls=40 if args.hidden <= 128 else 6)
    print(f"plain-PyTorch SAC v{args.version} update, 2x{args.hidden}, batch {args.batch}: {ms:.2f} ms")


if __name__ == "__main__":
    main()
