"""The API shared by every Bayesian world model of the library.

A world model maps ``(s, a)`` to ``N`` diagonal Gaussians over the state change ``Δs`` —
members of an ensemble, dropout masks or posterior samples. Networks work in normalised
space (inputs and targets standardised by a :class:`Normalizer` fitted on the data); the
public methods speak raw units unless asked otherwise.
"""

from __future__ import annotations

import abc
import contextlib
import logging
from typing import Any, NamedTuple, Sequence

import torch
from tensordict import TensorDictBase, tensorclass
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey

from torchrl_bmbrl.models.networks import INITS, GaussianMLP
from torchrl_bmbrl.models.normalizer import Normalizer

logger = logging.getLogger(__name__)


@tensorclass(shadow=True)
class GaussianPrediction:
    """``N`` diagonal Gaussians per input, the sample/member dim right before the feature dim.

    Attributes:
        loc: means, ``[*batch, N, D]``.
        var: variances (aleatoric), ``[*batch, N, D]``.

    Example:
        >>> p = GaussianPrediction(loc=torch.zeros(5, 4, 3), var=torch.ones(5, 4, 3), batch_size=[5, 4])
        >>> p.shape, p[0].loc.shape
        (torch.Size([5, 4]), torch.Size([4, 3]))
    """

    loc: torch.Tensor
    var: torch.Tensor


@tensorclass(shadow=True)
class PredictiveMoments:
    """A single Gaussian summary of the predictive distribution.

    Attributes:
        loc: predictive mean, ``[*batch, D]``.
        epistemic_cov: covariance of the mean over the model posterior, ``[*batch, D, D]``.
        aleatoric_var: expected observation-noise variance, ``[*batch, D]``.

    Example:
        >>> m = PredictiveMoments(loc=torch.zeros(5, 2), epistemic_cov=torch.eye(2).expand(5, 2, 2),
        ...                       aleatoric_var=torch.ones(5, 2), batch_size=[5])
        >>> m.cov[0]
        tensor([[2., 0.],
                [0., 2.]])
    """

    loc: torch.Tensor
    epistemic_cov: torch.Tensor
    aleatoric_var: torch.Tensor

    @property
    def cov(self) -> torch.Tensor:
        """Total predictive covariance ``epistemic_cov + diag(aleatoric_var)``."""
        return self.epistemic_cov + torch.diag_embed(self.aleatoric_var)

    @classmethod
    def from_samples(cls, loc: torch.Tensor, var: torch.Tensor, *, unbiased: bool = True) -> "PredictiveMoments":
        """Moment matching of ``N`` Gaussians ``loc, var [*batch, N, D]`` (members or samples).

        The epistemic covariance of the ``N`` means divides by ``N − 1`` (``unbiased=True``,
        the authors' ``var(dim=0)``) or by ``N`` (the exact moments of the equal-weight mixture).

        Example:
            >>> m = PredictiveMoments.from_samples(torch.tensor([[[0.0], [2.0]]]), torch.ones(1, 2, 1))
            >>> m.loc, m.epistemic_cov, m.aleatoric_var
            (tensor([[1.]]), tensor([[[2.]]]), tensor([[1.]]))
            >>> PredictiveMoments.from_samples(torch.tensor([[[0.0], [2.0]]]), torch.ones(1, 2, 1), unbiased=False).epistemic_cov
            tensor([[[1.]]])
        """
        mean = loc.mean(-2)
        dev = loc - mean.unsqueeze(-2)
        cov = dev.transpose(-1, -2) @ dev / (loc.shape[-2] - 1 if unbiased else loc.shape[-2])
        return cls(loc=mean, epistemic_cov=cov, aleatoric_var=var.mean(-2), batch_size=loc.shape[:-2])


class HeldDraw:
    """A draw pool (see :meth:`BayesianWorldModel.draw_pool`) that hands every forward the same
    draw: one set of posterior samples held for a rollout (:meth:`BayesianWorldModel.held_draw`)."""

    def __init__(self, draw):
        self.draw = draw

    def take(self):
        return self.draw


def minibatches(n: int, batch_size: int) -> int:
    """Minibatches of an epoch over ``n`` rows: full ones only, the last partial one dropped
    unless it is the only one.

    Example:
        >>> minibatches(40, 16), minibatches(10, 16)
        (2, 1)
    """
    return max(n // batch_size, 1)


class FitPlan(NamedTuple):
    """What :meth:`BayesianWorldModel.before_fit` decided for one :meth:`~BayesianWorldModel.fit`.

    Attributes:
        train_index: the rows of the data the MAP epochs train on (``None``: all of them);
            a MAP objective spreads its prior over that many transitions.
        context: whatever the model's :meth:`~BayesianWorldModel.fit_epoch` and
            :meth:`~BayesianWorldModel.after_fit` need from this fit (``None`` by default).
    """

    train_index: torch.Tensor | None = None
    context: Any = None


class BayesianWorldModel(TensorDictModuleBase, abc.ABC):
    """Base class of the world models: normalisation, fitting, prediction, TensorDict I/O.

    Subclasses implement :meth:`_sample_normalized` (``N`` Gaussians over the normalised
    ``Δs``), :meth:`training_output` (what the training loss scores on a normalised batch) and
    :meth:`reset_parameters`; they may list further :attr:`objectives` (with the public
    outputs those need, e.g. :meth:`SubnetLaplace.prior_terms`), override
    :meth:`_sample_for_forward` (extra outputs of :meth:`forward`) and
    :meth:`_moments_normalized` (closed-form moments).

    **The fitting protocol.** :class:`~torchrl_bmbrl.models.fitting.WorldModelFitter` (what
    :meth:`fit` runs) fits the normaliser, then calls, on the normalised data:
    :meth:`before_fit` once (returns a :class:`FitPlan`: which rows train, and a context),
    :meth:`fit_epoch` once per epoch (how an epoch draws its minibatches and steps the
    fitter), then :meth:`after_fit` once on all the rows (e.g. fit a posterior). Each has a
    default a model overrides where it differs.

    **Capabilities** are the model's to say, so that no code outside the models tests its
    class: :meth:`holds_draws` (from its settings, before it is built; :meth:`can_hold_draws`
    once it is), :attr:`objectives`, :meth:`carried_values` / :meth:`set_carried_values`
    (what a refit carries into the next fit and into the evaluation model) and
    :meth:`authors_parameter_count`.

    The training loss itself is :class:`~torchrl_bmbrl.objectives.WorldModelLoss`, a TorchRL
    ``LossModule``: :meth:`fit` is a convenience loop around it.

    Args:
        observation_dim: size of the state ``s``.
        action_dim: size of the action ``a``.

    Keyword Args:
        num_samples: ``N``, the members / samples per prediction (at least 2).
        observation_key, action_key: input keys of :meth:`forward`.
        next_observation_key: where the true next state is read from, when present, to
            write the normalised target ``Δs`` (used by prediction-error utilities).
        prediction_key: prefix of the output keys: ``(prefix, "loc")`` and
            ``(prefix, "var")`` hold the raw next state per sample; ``(prefix, "delta_loc")``
            and ``(prefix, "delta_var")`` the normalised ``Δs`` per sample, read by the
            utilities; ``(prefix, "delta_target")`` the normalised true ``Δs``; with a true
            next state also ``(prefix, "state_loc")`` and ``(prefix, "state_target")``, the
            predicted and true next states standardised with the input normaliser's state
            statistics (the authors' PERX error space).
        init: the networks' weight initialisation, ``"authors"`` (default) or ``"torch"``
            (see :class:`~torchrl_bmbrl.models.networks.GaussianMLP`).
        device, dtype: where the parameters live.
        generator: the initial weights' source (``None``: torch's global generator, as any
            ``nn.Module``).

    Attributes:
        sample_generator: the source of the forward's random draws (dropout masks, posterior
            samples) outside a :meth:`drawing_from` block; ``None`` (default): torch's
            global generator.

    Forward:
        ``forward(td)`` reads ``observation`` and ``action`` (``[*batch, D]``) and writes the
        keys above, shapes ``[*batch, N, D]``.

    Example:
        >>> from tensordict import TensorDict
        >>> from torchrl_bmbrl.models import DeepEnsemble
        >>> model = DeepEnsemble(3, 1, num_members=2, hidden_sizes=(8,))
        >>> isinstance(model, BayesianWorldModel)
        True
        >>> td = model(TensorDict({"observation": torch.randn(5, 3), "action": torch.randn(5, 1)}, [5]))
        >>> td["prediction", "loc"].shape, td["prediction", "delta_var"].shape
        (torch.Size([5, 2, 3]), torch.Size([5, 2, 3]))
    """

    #: Whether :meth:`predict_moments` is a closed form rather than the moments of the ``N``
    #: Gaussians that :meth:`forward` writes (an imagined step then reuses the forward's draw).
    closed_form_moments: bool = False

    #: The training objectives the model supports (see :class:`~torchrl_bmbrl.objectives.WorldModelLoss`).
    objectives: tuple[str, ...] = ("nll",)

    #: The options the repr shows before the networks and keys.
    repr_options: tuple[str, ...] = ("num_samples",)

    def __repr__(self) -> str:
        # TensorDictModuleBase's repr shows the networks and keys only; the options (how many
        # samples, which predictive, ...) decide what the model predicts, so they come first.
        options = ", ".join(f"{name}={getattr(self, name)!r}" for name in self.repr_options)
        return super().__repr__().replace("(\n", f"(\n    {options},\n", 1)

    def __init__(
        self,
        observation_dim: int,
        action_dim: int,
        *,
        num_samples: int,
        observation_key: NestedKey = "observation",
        action_key: NestedKey = "action",
        next_observation_key: NestedKey = ("next", "observation"),
        prediction_key: NestedKey = "prediction",
        init: str = "authors",
        device: torch.device | str | None = None,
        dtype: torch.dtype | None = None,
        generator: torch.Generator | None = None,
    ):
        super().__init__()
        if init not in INITS:
            raise ValueError(f"init={init!r}: expected one of {INITS}.")
        self.init = init
        self._init_generator = generator  # read by _gaussian_mlp while the subclass builds its network
        self.sample_generator: torch.Generator | None = None
        for name, value in (("observation_dim", observation_dim), ("action_dim", action_dim)):
            if not isinstance(value, int) or value < 1:
                raise ValueError(f"{name}={value!r}: expected a positive integer.")
        check_num_samples(num_samples)
        self.observation_dim = observation_dim
        self.action_dim = action_dim
        self.num_samples = num_samples
        self.normalizer = Normalizer(observation_dim + action_dim, observation_dim, device=device, dtype=dtype)
        self.observation_key = observation_key
        self.action_key = action_key
        self.next_observation_key = next_observation_key
        prefix = prediction_key if isinstance(prediction_key, tuple) else (prediction_key,)
        self.prediction_keys = {
            name: (*prefix, name)
            for name in ("loc", "var", "delta_loc", "delta_var", "delta_target", "state_loc", "state_target")
        }
        self.in_keys = [observation_key, action_key]
        self.out_keys = [self.prediction_keys[k] for k in ("loc", "var", "delta_loc", "delta_var")]

    # --- to implement ---------------------------------------------------------------
    @abc.abstractmethod
    def reset_parameters(self, *, generator: torch.Generator | None = None) -> None:
        """Re-initialises the network weights from ``generator`` (``None``: torch's global
        generator) and forgets any posterior."""

    @abc.abstractmethod
    def _sample_normalized(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(mean, var)`` of the normalised ``Δs``, ``[B, N, D]``, for normalised inputs ``[B, in]``."""

    @abc.abstractmethod
    def training_output(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The network's ``(mean, logvar)`` of the normalised ``Δs`` that the training loss
        scores, on a normalised batch as :meth:`fit_epoch` draws it (a deep ensemble: one
        output per member; MC dropout: one dropout mask)."""

    #: Members trained independently by one loss: the NLL is summed over them, so each
    #: member gets its standalone gradient (a deep ensemble's ``num_members``).
    independent_members: int = 1

    def _sample_for_forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, dict]:
        """:meth:`_sample_normalized` plus any extra outputs :meth:`forward` writes, as
        ``{full key: tensor}`` with the flat input batch as leading dim."""
        mean, var = self._sample_normalized(x)
        return mean, var, {}

    def _moments_normalized(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Moment-matched ``(loc, epistemic_cov, aleatoric_var)`` in normalised space."""
        moments = PredictiveMoments.from_samples(*self._sample_normalized(x))
        return moments.loc, moments.epistemic_cov, moments.aleatoric_var

    def fit_epoch(self, trainer, x, t, context, *, batch_size, generator) -> float:
        """Fitting protocol: one epoch of minibatch training over a fresh random order of the data.

        The last partial minibatch is dropped unless it is the only one (the authors'
        ``train_batches``), so every step sees ``batch_size`` rows.

        Args:
            trainer: the :class:`~torchrl_bmbrl.models.fitting.WorldModelFitter` of this
                fit: its ``loss_module`` scores a minibatch, its ``step(loss)`` takes an
                optimiser step.
            x, t: the normalised training inputs and targets.
            context: the :attr:`FitPlan.context` of :meth:`before_fit`.

        Keyword Args:
            batch_size: rows per minibatch.
            generator: the fit's stream, to draw the epoch's order from.

        Returns:
            The mean minibatch loss.
        """
        order = torch.randperm(x.shape[0], generator=generator, device="cpu").to(x.device)
        total, batches = 0.0, minibatches(x.shape[0], batch_size)
        for b in range(batches):
            idx = order[b * batch_size : (b + 1) * batch_size]
            total += trainer.step(trainer.loss_module.normalized_loss(x[idx], t[idx]))
        return total / batches

    def before_fit(self, x: torch.Tensor, t: torch.Tensor, *, generator: torch.Generator) -> FitPlan:
        """Fitting protocol: run before the epochs, on the full normalised data set ``x, t``.

        Returns:
            The :class:`FitPlan` of this fit: by default, every row, no context.
        """
        return FitPlan()

    def after_fit(self, x: torch.Tensor, t: torch.Tensor, context, *, generator: torch.Generator) -> None:
        """Fitting protocol: run after the epochs, on the full normalised data set, with the
        :attr:`FitPlan.context` of :meth:`before_fit` (nothing by default)."""

    # --- shared machinery -------------------------------------------------------------
    def _gaussian_mlp(self, hidden_sizes, activation, min_logvar, max_logvar, *, num_members=None) -> GaussianMLP:
        """The ``(s, a) -> (mean, logvar)`` network of ``Δs``, on the model's device and dtype."""
        return GaussianMLP(
            self.observation_dim + self.action_dim,
            self.observation_dim,
            hidden_sizes=check_hidden_sizes(hidden_sizes),
            activation=activation,
            min_logvar=min_logvar,
            max_logvar=max_logvar,
            num_members=num_members,
            init=self.init,
            device=self.device,
            dtype=self.dtype,
            generator=self._init_generator,
        )

    @property
    def device(self) -> torch.device:
        """The device of the model's parameters and statistics."""
        return self.normalizer.inputs.mean.device

    @property
    def dtype(self) -> torch.dtype:
        """The floating dtype of the model's parameters and statistics."""
        return self.normalizer.inputs.mean.dtype

    def fit(
        self,
        data,
        *,
        epochs: int,
        batch_size: int = 256,
        lr: float = 1e-3,
        weight_decay: float = 0.0,
        grad_clip: float | None = 5.0,
        reinitialize: bool = False,
        seed: int | None = None,
        train_noise: Sequence[float] = (0.0, 0.0, 0.0),
        max_updates: int | None = None,
        min_updates: int | None = None,
    ) -> list[float]:
        """Fits the normaliser and the model on transitions: one
        :class:`~torchrl_bmbrl.models.fitting.WorldModelFitter` run (see its
        :meth:`~torchrl_bmbrl.models.fitting.WorldModelFitter.fit` for the arguments).

        Returns:
            The mean training loss of each epoch.
        """
        # The trainer builds on the models (it calls their fit hooks): imported where both are complete.
        from torchrl_bmbrl.models.fitting import WorldModelFitter

        trainer = WorldModelFitter(self, lr=lr, weight_decay=weight_decay, grad_clip=grad_clip, train_noise=train_noise)
        return trainer.fit(data, epochs=epochs, batch_size=batch_size, reinitialize=reinitialize, seed=seed,
                           max_updates=max_updates, min_updates=min_updates)

    def training_tensors(self, data) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The raw ``(observation, action, next observation)`` of ``data`` as flat ``[B, D]``
        tensors on the model's device and dtype, checked for the keys, sizes and finite values."""
        td = _as_tensordict(data)
        keys = (self.observation_key, self.action_key, self.next_observation_key)
        missing = [k for k in keys if k not in td.keys(include_nested=True)]
        if missing:
            raise ValueError(f"Training data lacks the keys {missing}; expected {list(keys)}.")
        obs, act, next_obs = (td.get(k).reshape(-1, td.get(k).shape[-1]) for k in keys)
        if obs.shape[0] == 0:
            raise ValueError("Training data is empty: expected at least one transition.")
        self._check_features(obs, self.observation_dim, "observation")
        self._check_features(act, self.action_dim, "action")
        self._check_features(next_obs, self.observation_dim, "next observation")
        out = []
        for name, value in zip(("observation", "action", "next observation"), (obs, act, next_obs)):
            value = value.to(self.device, self.dtype)
            bad = ~torch.isfinite(value)
            if bad.any():
                row = int(bad.any(-1).nonzero()[0])
                raise ValueError(
                    f"Training data holds {int(bad.sum())} non-finite {name} values (first at "
                    f"transition {row}: {value[row].tolist()}); expected finite values."
                )
            out.append(value)
        return tuple(out)

    @staticmethod
    def _check_features(value: torch.Tensor, expected: int, name: str) -> None:
        if value.shape[-1] != expected:
            raise ValueError(f"{name} has {value.shape[-1]} features (shape {tuple(value.shape)}); expected {expected}.")

    def normalized_batch(
        self, observation: torch.Tensor, action: torch.Tensor, next_observation: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``(x, t)``: the normalised network input ``(s, a)`` and target ``Δs`` of raw
        transitions ``[*batch, D]``, with the normaliser as it stands."""
        self._check_features(observation, self.observation_dim, "observation")
        self._check_features(action, self.action_dim, "action")
        self._check_features(next_observation, self.observation_dim, "next observation")
        obs = observation.to(self.device, self.dtype)
        x = self.normalizer.normalize_input(torch.cat([obs, action.to(self.device, self.dtype)], -1))
        return x, self.normalizer.normalize_target(next_observation.to(self.device, self.dtype) - obs)

    def _inputs(self, observation: torch.Tensor, action: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Size]:
        self._check_features(observation, self.observation_dim, "observation")
        self._check_features(action, self.action_dim, "action")
        if observation.shape[:-1] != action.shape[:-1]:
            raise ValueError(
                f"observation batch shape {tuple(observation.shape[:-1])} differs from action batch shape "
                f"{tuple(action.shape[:-1])}."
            )
        batch = observation.shape[:-1]
        obs = observation.to(self.device, self.dtype).reshape(-1, self.observation_dim)
        act = action.to(self.device, self.dtype).reshape(-1, self.action_dim)
        return obs, self.normalizer.normalize_input(torch.cat([obs, act], -1)), batch

    def predict(self, observation: torch.Tensor, action: torch.Tensor, *, normalized: bool = False) -> GaussianPrediction:
        """The ``N`` predicted Gaussians over the next state.

        Args:
            observation: ``[*batch, obs_dim]``.
            action: ``[*batch, action_dim]``.

        Keyword Args:
            normalized: return Gaussians over the normalised ``Δs`` instead of the raw next
                state (the space the utilities work in).

        Returns:
            A :class:`GaussianPrediction` with ``loc``/``var`` of shape ``[*batch, N, obs_dim]``.
        """
        obs, x, batch = self._inputs(observation, action)
        mean, var = self._sample_normalized(x)
        if not normalized:
            mean = obs.unsqueeze(-2) + self.normalizer.denormalize_target(mean)
            var = var * self.normalizer.target_scale**2
        shape = (*batch, mean.shape[-2], self.observation_dim)
        return GaussianPrediction(loc=mean.reshape(shape), var=var.reshape(shape), batch_size=batch)

    def predict_members(self, observation: torch.Tensor, action: torch.Tensor) -> GaussianPrediction:
        """Member ``i``'s Gaussian over the next state for its own inputs: a rollout in which
        every particle keeps one member (TS∞) needs no other member's prediction.

        Args:
            observation: ``[N, B, obs_dim]``, row ``i`` for member/sample ``i``.
            action: ``[N, B, action_dim]``.

        Returns:
            A :class:`GaussianPrediction` with ``loc``/``var`` of shape ``[N, B, obs_dim]``.
            This base version predicts every member for every input and keeps the diagonal;
            :class:`~torchrl_bmbrl.models.DeepEnsemble` runs each member on its inputs only.
        """
        n = self.num_samples
        if observation.shape[0] != n or action.shape[0] != n:
            raise ValueError(f"predict_members: leading dims {observation.shape[0]}, {action.shape[0]}; expected N={n}.")
        pred = self.predict(observation, action)  # [N, B, N, D]
        index = torch.arange(n, device=pred.loc.device)
        loc, var = pred.loc[index, :, index], pred.var[index, :, index]
        return GaussianPrediction(loc=loc, var=var, batch_size=loc.shape[:-1])

    def predict_moments(self, observation: torch.Tensor, action: torch.Tensor, *, normalized: bool = False) -> PredictiveMoments:
        """A single Gaussian summary of the predictive distribution.

        Closed form for a linearised Laplace model, moment-matched over the ``N`` samples
        for the others.

        Returns:
            A :class:`PredictiveMoments` with ``loc [*batch, D]``, ``epistemic_cov
            [*batch, D, D]`` and ``aleatoric_var [*batch, D]`` (raw next state unless
            ``normalized``).
        """
        obs, x, batch = self._inputs(observation, action)
        loc, cov, var = self._moments_normalized(x)
        if not normalized:
            scale = self.normalizer.target_scale
            loc = obs + self.normalizer.denormalize_target(loc)
            cov = cov * scale.unsqueeze(-1) * scale
            var = var * scale**2
        d = self.observation_dim
        return PredictiveMoments(
            loc=loc.reshape(*batch, d),
            epistemic_cov=cov.reshape(*batch, d, d),
            aleatoric_var=var.reshape(*batch, d),
            batch_size=batch,
        )

    def normalize_delta(self, observation: torch.Tensor, next_observation: torch.Tensor) -> torch.Tensor:
        """The normalised state change ``(s' − s − mean) / std``, the target space of the networks."""
        delta = next_observation.to(self.device, self.dtype) - observation.to(self.device, self.dtype)
        return self.normalizer.normalize_target(delta)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        observation = tensordict.get(self.observation_key)
        action = tensordict.get(self.action_key)
        obs, x, batch = self._inputs(observation, action)
        mean, var, extras = self._sample_for_forward(x)
        shape = (*batch, mean.shape[-2], self.observation_dim)
        keys = self.prediction_keys
        tensordict.set(keys["delta_loc"], mean.reshape(shape))
        tensordict.set(keys["delta_var"], var.reshape(shape))
        tensordict.set(keys["loc"], (obs.unsqueeze(-2) + self.normalizer.denormalize_target(mean)).reshape(shape))
        tensordict.set(keys["var"], (var * self.normalizer.target_scale**2).reshape(shape))
        next_obs = tensordict.get(self.next_observation_key, None)
        if next_obs is not None:
            tensordict.set(keys["delta_target"], self.normalize_delta(observation, next_obs))
            d = self.observation_dim
            mean, std = self.normalizer.inputs.mean[:d], self.normalizer.inputs.std[:d]
            tensordict.set(keys["state_loc"], (tensordict.get(keys["loc"]) - mean) / std)
            tensordict.set(keys["state_target"], (next_obs.to(self.device, self.dtype) - mean) / std)
        for key, value in extras.items():
            tensordict.set(key, value.reshape(*batch, *value.shape[1:]))
        return tensordict

    def draw_pool(self, size: int, *, generator: torch.Generator | None = None) -> Any | None:
        """A pool of the random draws of the next ``size`` forwards, made together (one per
        forward, each as fresh as a forward's own), for forwards run inside :meth:`drawing_from`;
        ``None`` where a forward draws nothing worth pooling (members, dropout masks).

        Args:
            size: forwards per refill.
            generator: the draws' source (``None``: the global RNG).
        """
        return None

    def posterior_shrinkage(self) -> float | None:
        """Posterior over prior variance of the Bayesian weights, averaged over them: near 1 when
        the data leave the prior as it was, near 0 when they pin the weights down. ``None`` for a
        model without an explicit weight prior (ensembles, MC dropout)."""
        return None

    @classmethod
    def holds_draws(cls, settings) -> bool:
        """Whether a model of this class with ``settings`` keeps its ``N`` samples between
        forwards, so that :meth:`held_draw` can hold them for a rollout (what TS∞ propagation
        needs). By default, where its ``N`` samples are its :attr:`independent_members` (fixed
        functions); not otherwise (MC dropout draws its masks anew in every forward).

        Args:
            settings: the model's options as attributes: its config section (checked before
                a model is built) or the model itself (:meth:`can_hold_draws`).

        Example:
            >>> from torchrl_bmbrl.models import DeepEnsemble, MCDropout
            >>> DeepEnsemble.holds_draws(None), MCDropout.holds_draws(None)
            (True, False)
        """
        return getattr(settings, "independent_members", 1) == getattr(settings, "num_samples", None)

    def can_hold_draws(self) -> bool:
        """Whether :meth:`held_draw` can hold this model's samples for a rollout: its class's
        :meth:`holds_draws` of its own settings."""
        return type(self).holds_draws(self)

    def carried_values(self) -> dict[str, float]:
        """What this model carries from one fit into the next, and into a run's evaluation
        model (the run dir's ``model_hyperparameters.csv``): name → value; none by default
        (a Laplace model carries its prior precision and noise std)."""
        return {}

    def set_carried_values(self, **values: float) -> None:
        """Sets what :meth:`carried_values` names, e.g. the values an exploration's last fit
        left, before a fit.

        Raises:
            ValueError: for a value this model does not carry.
        """
        if values:
            raise ValueError(f"{type(self).__name__} carries nothing between fits; got {sorted(values)}.")

    def authors_parameter_count(self) -> int:
        """The numbers the authors' implementation stores for this model: as
        :meth:`num_stored_parameters` unless the model says otherwise (a subnet Laplace's
        full ``S × S`` posterior matrix)."""
        return self.num_stored_parameters()

    def held_draw(self, *, generator: torch.Generator | None = None) -> HeldDraw | None:
        """One draw of the model's ``N`` samples, to be held for a whole rollout (PETS's TS∞):
        pass it to :meth:`drawing_from` and every forward inside reuses it. ``None`` where the
        ``N`` samples already persist between forwards (ensemble members).

        Raises:
            ValueError: for a model whose samples are drawn anew inside every forward and
                cannot be held (MC dropout's masks, linearised Laplace).
        """
        if not self.can_hold_draws():
            raise ValueError(
                f"{type(self).__name__} draws its {self.num_samples} samples anew inside every forward: they cannot be "
                "held for a rollout (TS∞); expected a DeepEnsemble or a Laplace MC model."
            )
        if self.independent_members == self.num_samples:
            return None
        return HeldDraw(self.draw_pool(1, generator=generator).take())

    @contextlib.contextmanager
    def drawing_from(self, pool: Any | None):
        """Forwards inside take their random draws from ``pool`` (of :meth:`draw_pool`; ``None``:
        their own), e.g. each step of an imagined rollout.

        Example:
            >>> from tensordict import TensorDict
            >>> from torchrl_bmbrl.models import DeepEnsemble
            >>> model = DeepEnsemble(3, 1, num_members=4, hidden_sizes=(8,))
            >>> td = TensorDict({"observation": torch.zeros(2, 3), "action": torch.zeros(2, 1)}, [2])
            >>> with model.drawing_from(model.draw_pool(16)):
            ...     model(td)["prediction", "loc"].shape
            torch.Size([2, 4, 3])
        """
        previous, self._draw_pool = getattr(self, "_draw_pool", None), pool
        try:
            yield self
        finally:
            self._draw_pool = previous

    def num_stored_parameters(self) -> int:
        """Numbers stored to make predictions: network weights plus any posterior factor."""
        return sum(p.numel() for p in self.parameters())


def check_num_samples(n) -> None:
    if not isinstance(n, int) or isinstance(n, bool) or n < 2:
        raise ValueError(f"N={n!r} samples/members: expected an integer >= 2 (a spread needs two).")


def check_hidden_sizes(hidden_sizes: Sequence[int]) -> tuple[int, ...]:
    sizes = tuple(hidden_sizes)
    if not sizes or any(not isinstance(h, int) or h < 1 for h in sizes):
        raise ValueError(f"hidden_sizes={hidden_sizes!r}: expected a non-empty sequence of positive integers.")
    return sizes


def _as_tensordict(data) -> TensorDictBase:
    if isinstance(data, TensorDictBase):
        return data
    # A TorchRL replay buffer: read its storage in insertion order, without sampling.
    storage = getattr(data, "storage", None)
    if storage is not None and hasattr(data, "__len__"):
        n = len(data)
        if n == 0:
            raise ValueError("The replay buffer is empty: expected at least one transition.")
        return storage[:n]
    raise ValueError(f"data of type {type(data).__name__}: expected a TensorDict or a TorchRL replay buffer.")

