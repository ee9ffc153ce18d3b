"""A toy world-model kind in one file: the model, its config beside it, one registration.

``ToyModel`` is one Gaussian MLP whose ``N`` samples are its mean shifted by ``N`` fixed
offsets of size ``spread``, a field of its own. It counts its forwards, so a test can see it
was the model a run used.
"""

from __future__ import annotations

import dataclasses

import torch

from torchrl_bmbrl.configs.registry import register_model_kind
from torchrl_bmbrl.configs.schema import ModelConfig
from torchrl_bmbrl.models.base import BayesianWorldModel


class ToyModel(BayesianWorldModel):
    forwards = 0  # every instance's sampling forwards

    def __init__(self, observation_dim, action_dim, *, num_samples, hidden_sizes, activation, spread, device="cpu",
                 generator=None, init="authors", objective="nll"):
        super().__init__(observation_dim, action_dim, num_samples=num_samples, init=init, device=device, generator=generator)
        self.net = self._gaussian_mlp(tuple(hidden_sizes), activation, -5.0, -1.0)
        offsets = torch.linspace(-1.0, 1.0, num_samples, device=device).unsqueeze(-1) * spread
        self.register_buffer("offsets", offsets)

    def reset_parameters(self, *, generator=None):
        self.net.reset_parameters(generator=generator)

    def training_output(self, x):
        return self.net(x)

    def _sample_normalized(self, x):
        type(self).forwards += 1
        mean, logvar = self.net(x)
        return mean.unsqueeze(-2) + self.offsets, logvar.exp().unsqueeze(-2).expand(*mean.shape[:-1], self.num_samples, -1)


@dataclasses.dataclass
class ToyConfig(ModelConfig):
    _target_: str = f"{__name__}.ToyModel"
    kind: str = "toy"
    spread: float = 0.1


register_model_kind("toy", ToyConfig, model=ToyModel)
