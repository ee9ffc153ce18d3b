"""Small batched TorchRL environments whose optimal policies are known in closed form.

Importable from tests (``from toy_envs import ...``; pytest puts ``tests/`` on the path).
"""

from __future__ import annotations

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Composite, Unbounded
from torchrl.envs import EnvBase


class ToyTargetEnv(EnvBase):
    """A batched contextual bandit: hit a state-dependent target with the action.

    The state ``s ∈ [−1, 1]`` (1-D) is drawn uniformly at every reset and step, independently of
    the action, so each step is a fresh decision. The action ``a ∈ [−1, 1]`` earns

    - ``reward = −(a − gain·s)²`` (optimal policy ``a* = gain·s``, optimal reward 0),
    - ``alt_reward = −(a + gain·s)²`` (optimal policy ``a* = −gain·s``),

    both under ``"next"`` (``alt_reward`` is a second reward entry, like a utility). A uniform
    random action earns ``−(1/3 + gain²/3)`` per step on average. Episodes never end by
    themselves; truncation is the caller's business.

    Args:
        batch_size: number of parallel sub-envs.
        gain: slope of the target in the state, ``|gain| <= 1``.
        device: device of the tensors.
        seed: seed of the env's private generator.
    """

    def __init__(
        self, *, batch_size=(64,), gain: float = 0.5, device="cpu", seed: int | None = None
    ):
        if not abs(gain) <= 1:
            raise ValueError(f"ToyTargetEnv: gain={gain}, expected |gain| <= 1.")
        super().__init__(device=device, batch_size=torch.Size(batch_size))
        self.gain = gain
        shape = (*self.batch_size, 1)
        self.observation_spec = Composite(
            observation=Bounded(-1.0, 1.0, shape=shape, device=self.device),
            shape=self.batch_size,
        )
        self.action_spec = Bounded(-1.0, 1.0, shape=shape, device=self.device)
        self.reward_spec = Composite(
            reward=Unbounded(shape=shape, device=self.device),
            alt_reward=Unbounded(shape=shape, device=self.device),
            shape=self.batch_size,
        )
        self.rng = torch.Generator(device=self.device)
        self._set_seed(seed)

    def _draw_states(self) -> torch.Tensor:
        shape = (*self.batch_size, 1)
        return torch.rand(shape, generator=self.rng, device=self.device) * 2 - 1

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        done = torch.zeros((*self.batch_size, 1), dtype=torch.bool, device=self.device)
        return TensorDict(
            {
                "observation": self._draw_states(),
                "done": done,
                "terminated": done.clone(),
            },
            self.batch_size,
            device=self.device,
        )

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        state, action = tensordict["observation"], tensordict["action"]
        target = self.gain * state
        done = torch.zeros((*self.batch_size, 1), dtype=torch.bool, device=self.device)
        return TensorDict(
            {
                "observation": self._draw_states(),
                "reward": -((action - target) ** 2),
                "alt_reward": -((action + target) ** 2),
                "done": done,
                "terminated": done.clone(),
            },
            self.batch_size,
            device=self.device,
        )

    def _set_seed(self, seed: int | None) -> None:
        if seed is None:
            self.rng.seed()
        else:
            # Not `seed` itself: with torch.manual_seed(seed) the random actions would then be
            # the very numbers drawn for the states (a == s).
            self.rng.manual_seed(int(np.random.SeedSequence([seed, 1]).generate_state(1)[0]))


def policy_error(policy, *, gain: float, sign: float = 1.0, n: int = 201, device="cpu") -> float:
    """Mean squared distance of a policy's actions to the optimum ``sign·gain·s`` on a grid."""
    states = torch.linspace(-1, 1, n, device=device).unsqueeze(-1)
    with torch.no_grad():
        td = policy(TensorDict({"observation": states}, [n], device=device))
    return ((td["action"] - sign * gain * states) ** 2).mean().item()
