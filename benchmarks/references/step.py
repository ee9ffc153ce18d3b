"""A plain-PyTorch imagined step at the quickstart's sizes: the floor that the imagined env's step is timed against.

One step of :class:`PlainStep` for ``batch`` (32) actors runs what the imagined env computes per step:

- the ``num_samples`` sampled networks (2 x 64 SiLU, a Gaussian head of mean and log-variance over the state
  change) as one ``baddbmm`` per layer on the normalised ``(s, a)``;
- moment matching over the samples: the mean of the means, and the mean of the variances plus the
  variance of the means;
- the quickstart's utility on those moments: the diagonal Gaussian's entropy, squashed to ``3.5 sigmoid(H / 100)``;
- the next state: ``s`` plus a draw of the state change from the matched Gaussian, de-normalised.

The weights are fixed random numbers and the normalisers the identity: the timing does not depend on them.

Use it from another script: ``step = PlainStep(32); step(*step.example_inputs())``. Run alone:
``python benchmarks/references/step.py [num_samples=8]`` prints the median milliseconds of one step.
"""

from __future__ import annotations

import math
import statistics
import sys
import time

import torch
from torch.nn import functional as F

#: The quickstart's sizes: state, action, hidden units, actors.
OBS_DIM, ACT_DIM, HIDDEN, BATCH = 17, 6, 64, 32


class PlainStep:
    """``num_samples`` sampled networks and the step of their moment-matched prediction; ``step(s, a) -> (s', utility)``."""

    def __init__(self, num_samples: int = 8, *, batch: int = BATCH, hidden: int = HIDDEN, obs_dim: int = OBS_DIM,
                 act_dim: int = ACT_DIM, seed: int = 0):
        self.num_samples, self.batch, self.obs_dim, self.act_dim = num_samples, batch, obs_dim, act_dim
        self.generator = torch.Generator().manual_seed(seed)
        sizes = [(obs_dim + act_dim, hidden), (hidden, hidden), (hidden, 2 * obs_dim)]
        #: ``[(W [N, in, out], b [N, 1, out])]`` per layer.
        self.layers = [(0.1 * torch.randn(num_samples, i, o, generator=self.generator),
                        0.1 * torch.randn(num_samples, 1, o, generator=self.generator)) for i, o in sizes]
        self.input_loc, self.input_scale = torch.zeros(obs_dim + act_dim), torch.ones(obs_dim + act_dim)
        self.delta_loc, self.delta_scale = torch.zeros(obs_dim), torch.ones(obs_dim)
        self.entropy_offset = 0.5 * obs_dim * (1.0 + math.log(2.0 * math.pi))

    def example_inputs(self):
        """A state batch ``[B, D]`` and an action batch ``[B, A]`` in ``[-1, 1]``."""
        s = torch.randn(self.batch, self.obs_dim, generator=self.generator)
        a = torch.rand(self.batch, self.act_dim, generator=self.generator) * 2 - 1
        return s, a

    @torch.no_grad()
    def __call__(self, s, a, noise=None):
        """One step of every actor; ``noise`` ``[B, D]``: the draw's standard normals (default: drawn here)."""
        h = ((torch.cat([s, a], -1) - self.input_loc) / self.input_scale).expand(self.num_samples, *s.shape[:-1], -1)
        (w1, b1), (w2, b2), (w3, b3) = self.layers
        h = F.silu(torch.baddbmm(b1, h, w1))
        h = F.silu(torch.baddbmm(b2, h, w2))
        loc, log_var = torch.baddbmm(b3, h, w3).chunk(2, -1)
        mean = loc.mean(0)
        var = log_var.exp().mean(0) + loc.var(0, unbiased=False)
        entropy = self.entropy_offset + 0.5 * var.log().sum(-1)
        utility = 3.5 * torch.sigmoid(entropy / 100.0)
        if noise is None:
            noise = torch.randn(mean.shape, generator=self.generator)
        return s + (mean + var.sqrt() * noise) * self.delta_scale + self.delta_loc, utility


def median_ms(step: PlainStep, *, calls: int = 500, rounds: int = 7, warmup: int = 50) -> float:
    """The median over ``rounds`` of the milliseconds per step, after ``warmup`` steps."""
    s, a = step.example_inputs()
    for _ in range(warmup):
        step(s, a)
    per_round = []
    for _ in range(rounds):
        start = time.perf_counter()
        for _ in range(calls):
            step(s, a)
        per_round.append((time.perf_counter() - start) / calls * 1e3)
    return statistics.median(per_round)


if __name__ == "__main__":
    samples = int(sys.argv[1]) if len(sys.argv) > 1 else 8
    ms = median_ms(PlainStep(samples))
    print(f"plain-PyTorch imagined step, {samples} samples x 2x{HIDDEN}, {BATCH} actors: {ms:.3f} ms")
