"""The training loss of a :class:`~torchrl_bmbrl.models.base.BayesianWorldModel` as a TorchRL ``LossModule``.

:meth:`BayesianWorldModel.fit` is a convenience loop around :class:`WorldModelLoss`; a TorchRL
training loop (replay buffer, optimiser, trainer hooks) can drive the same loss directly.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Sequence

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey
from torchrl.objectives import LossModule

#: The training objectives of a world model's networks (a model lists those it supports in its
#: ``objectives``): ``"nll"``, every model's; ``"map"``, the SubnetLaplace's (its prior is the
#: Laplace prior precision). The config schema and the models read this one list.
OBJECTIVES = ("nll", "map")


def check_objective(objective: str, supported: Sequence[str], *, owner: str) -> None:
    """Raises ``ValueError`` unless ``objective`` is one of ``supported`` (of :data:`OBJECTIVES`),
    naming ``owner`` (the model kind or class) and, for ``"map"``, the models that have it.

    Example:
        >>> check_objective("map", ("nll",), owner="DeepEnsemble")
        Traceback (most recent call last):
            ...
        ValueError: objective='map': DeepEnsemble supports ('nll',) ('map' is the SubnetLaplace objective: its prior is the Laplace prior precision).
    """
    if objective in supported:
        return
    hint = " ('map' is the SubnetLaplace objective: its prior is the Laplace prior precision)" if objective == "map" else ""
    raise ValueError(f"objective={objective!r}: {owner} supports {tuple(supported)}{hint}.")


def gaussian_nll_terms(mean: torch.Tensor, logvar: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Per entry ``(μ − t)² / σ² + log σ²``: twice the Gaussian NLL, up to ``log 2π``."""
    return (mean - target) ** 2 * torch.exp(-logvar) + logvar


def gaussian_nll(mean: torch.Tensor, logvar: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """The training loss ``mean((μ − t)² / σ² + log σ²)`` (Gaussian NLL up to constants)."""
    return gaussian_nll_terms(mean, logvar, target).mean()




def map_objective(
    mean: torch.Tensor,
    logvar: torch.Tensor,
    target: torch.Tensor,
    *,
    sq_norm: torch.Tensor,
    num_parameters: int,
    prior_precision: float,
) -> torch.Tensor:
    """The authors' LapMCRenyi minibatch loss (their ``DynamicsModel.loss`` with a prior):
    ``Σ_batch Σ_d ((μ − t)²/σ² + log σ²) − Σ_θ log N(θ; 0, 1/λ)``.

    The prior's negative log density is ``λ/2 · ‖θ‖² + P/2 · log(2π/λ)`` over the ``P``
    parameters, added whole to every minibatch (not a ``B/n`` share of it).

    Args:
        mean, logvar: the network's outputs on the minibatch.
        target: the normalised targets.

    Keyword Args:
        sq_norm: ``‖θ‖²`` over the parameters under the prior.
        num_parameters: ``P``, how many parameters ``sq_norm`` sums over.
        prior_precision: ``λ``.

    Example:
        >>> z = torch.zeros(2, 1)
        >>> map_objective(z, z, z, sq_norm=torch.tensor(0.0), num_parameters=1, prior_precision=2 * math.pi)
        tensor(0.)
    """
    nll = gaussian_nll_terms(mean, logvar, target).sum()
    prior = 0.5 * prior_precision * sq_norm + 0.5 * num_parameters * math.log(2 * math.pi / prior_precision)
    return nll + prior


def check_train_noise(train_noise: Sequence[float]) -> tuple[float, float, float]:
    """``train_noise`` as three floats ``(state, action, target)``.

    Raises:
        ValueError: unless it holds three finite stds >= 0.
    """
    noise = tuple(float(v) for v in train_noise)
    if len(noise) != 3 or not all(math.isfinite(v) and v >= 0 for v in noise):
        raise ValueError(
            f"train_noise={tuple(train_noise)!r}: expected three finite stds >= 0 (state, action, target)."
        )
    return noise


class WorldModelLoss(LossModule):
    """The training loss of a Bayesian world model, read from raw transitions.

    ``forward(td)`` reads the observation, action and next observation, normalises them with
    the model's normaliser as it stands (:meth:`BayesianWorldModel.fit` refits it; a custom
    loop fits ``model.normalizer`` itself first), adds the ``train_noise`` to the normalised
    inputs and targets, and returns the loss under ``"loss_world_model"``:

    - ``"nll"`` (every model): the mean Gaussian NLL ``mean((μ − t)²/σ² + log σ²)`` (a deep
      ensemble sums it over its members, so each member gets its standalone gradient);
    - ``"map"`` (:class:`~torchrl_bmbrl.models.laplace.SubnetLaplace` only): the authors'
      LapMCRenyi loss, exactly as their ``DynamicsModel.loss`` computes it on every minibatch:
      ``Σ_batch Σ_d ((μ − t)²/σ² + log σ²) − Σ_θ log N(θ; 0, 1/λ)``, the whole prior over
      every network parameter at the model's current prior precision ``λ``.

    :meth:`normalized_loss` is the same loss on tensors already in normalised space, which
    :meth:`BayesianWorldModel.fit` uses on its once-normalised data.

    The batch may have several dims; a deep ensemble reads ``[N, B]`` batches as one
    minibatch per member and shares a ``[B]`` batch among all of them. A Laplace model
    trained this way still needs ``model.fit_posterior(data)`` before it predicts.

    Args:
        world_model: the model to train; its parameters are this module's parameters.

    Keyword Args:
        objective: ``"nll"`` or ``"map"``; default: the model's own ``objective`` (``"nll"``
            for the models without one).
        train_noise: stds ``(state, action, target)`` of Gaussian noise added to every batch
            in normalised units, a regulariser (default none).
        generator: the training noise's source (``None``: torch's global generator);
            :meth:`BayesianWorldModel.fit` passes its seeded generator.

    Keys:
        ``in_keys`` are the model's ``observation_key``, ``action_key`` and
        ``next_observation_key``, changed with ``set_keys(observation=...,
        action=..., next_observation=...)``; ``out_keys`` is ``["loss_world_model"]``.

    Raises:
        ValueError: at construction, for an objective the model does not support (e.g.
            ``"map"`` on a deep ensemble) or a bad ``train_noise``; in :meth:`forward`, for missing keys or wrong feature sizes.

    Example:
        >>> from tensordict import TensorDict
        >>> from torchrl_bmbrl.models import DeepEnsemble
        >>> model = DeepEnsemble(3, 1, num_members=4, hidden_sizes=(16, 16))
        >>> data = TensorDict({"observation": torch.randn(64, 3), "action": torch.randn(64, 1),
        ...                    ("next", "observation"): torch.randn(64, 3)}, [64])
        >>> model.normalizer.fit(torch.cat([data["observation"], data["action"]], -1),
        ...                      data["next", "observation"] - data["observation"])
        >>> loss_module = WorldModelLoss(model, train_noise=(0.002, 0.002, 0.0))
        >>> optimizer = torch.optim.Adam(loss_module.parameters(), lr=1e-3)
        >>> for batch in data.split(16):
        ...     loss = loss_module(batch)["loss_world_model"]
        ...     optimizer.zero_grad()
        ...     loss.backward()
        ...     optimizer.step()
        >>> loss_module.out_keys
        ['loss_world_model']
        >>> WorldModelLoss(model, objective="map")  # doctest: +ELLIPSIS
        Traceback (most recent call last):
            ...
        ValueError: objective='map': DeepEnsemble supports ('nll',) ('map' is the SubnetLaplace objective: ...).
    """

    @dataclasses.dataclass
    class _AcceptedKeys:
        """Configurable input keys, see :meth:`set_keys`.

        Attributes:
            observation: the state ``s``.
            action: the action ``a``.
            next_observation: the next state ``s'``.
        """

        observation: NestedKey = "observation"
        action: NestedKey = "action"
        next_observation: NestedKey = ("next", "observation")

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys
    #: Where :meth:`forward` writes the loss.
    loss_key = "loss_world_model"

    def __init__(
        self,
        world_model,
        *,
        objective: str | None = None,
        train_noise: Sequence[float] = (0.0, 0.0, 0.0),
        generator: torch.Generator | None = None,
    ):
        # Duck-typed: the loss reads only the model's public training outputs (and the
        # models import this module, not the other way round).
        if not all(hasattr(world_model, name) for name in ("training_output", "objectives", "normalized_batch")):
            raise ValueError(f"world_model of type {type(world_model).__name__}: expected a BayesianWorldModel.")
        if objective is None:
            objective = getattr(world_model, "objective", "nll")
        check_objective(objective, world_model.objectives, owner=type(world_model).__name__)
        noise = check_train_noise(train_noise)
        super().__init__()
        self.world_model = world_model
        self.objective = objective
        self.train_noise = noise
        self.generator = generator
        self.set_keys(
            observation=world_model.observation_key,
            action=world_model.action_key,
            next_observation=world_model.next_observation_key,
        )
        self.out_keys = [self.loss_key]

    def _set_in_keys(self) -> None:
        keys = self.tensor_keys
        self.in_keys = [keys.observation, keys.action, keys.next_observation]

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        # No value estimator: only the input keys follow set_keys.
        self._set_in_keys()

    def normalized_loss(self, x: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        """The loss of a batch already in normalised space: training noise, then the objective.

        :meth:`forward` is this on the normalised transitions it reads;
        :meth:`BayesianWorldModel.fit` normalises its data once and calls it on every minibatch.

        Args:
            x: normalised inputs ``(s, a)``, ``[*batch, obs_dim + action_dim]``.
            t: normalised targets ``Δs``, ``[*batch, obs_dim]``.

        Returns:
            The scalar loss.
        """
        state, action, target = self.train_noise
        if state or action:
            d = self.world_model.observation_dim
            scale = torch.cat([x.new_full((d,), state), x.new_full((x.shape[-1] - d,), action)])
            x = x + scale * self._noise(x)
        if target:
            t = t + target * self._noise(t)
        return self.objective_loss(x, t)

    def objective_loss(self, x: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        """The objective on a normalised batch, without training noise: ``"nll"``, the mean
        Gaussian NLL of the model's :meth:`~BayesianWorldModel.training_output` (summed over a
        deep ensemble's members), or ``"map"``, :func:`map_objective` at the model's
        :meth:`~torchrl_bmbrl.models.laplace.SubnetLaplace.prior_terms`."""
        mean, logvar = self.world_model.training_output(x)
        if self.objective == "map":
            sq_norm, num_parameters, prior_precision = self.world_model.prior_terms()
            return map_objective(mean, logvar, t, sq_norm=sq_norm, num_parameters=num_parameters, prior_precision=prior_precision)
        return gaussian_nll(mean, logvar, t) * self.world_model.independent_members

    def _noise(self, like: torch.Tensor) -> torch.Tensor:
        if self.generator is None:
            return torch.randn_like(like)
        # The generator lives on the CPU (a fit's minibatch order): draw there, then move.
        return torch.randn(like.shape, generator=self.generator, dtype=like.dtype).to(like.device)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """The loss of the transitions in ``tensordict``, as ``TensorDict(loss_world_model=...)``."""
        values = [tensordict.get(key, None) for key in self.in_keys]
        missing = [key for key, value in zip(self.in_keys, values) if value is None]
        if missing:
            raise ValueError(f"The batch lacks the keys {missing}; expected {list(self.in_keys)}.")
        loss = self.normalized_loss(*self.world_model.normalized_batch(*values))
        return TensorDict({self.loss_key: loss}, batch_size=[])
