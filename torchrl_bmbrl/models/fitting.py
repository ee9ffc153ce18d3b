"""The world model's fit loop (after mbrl-lib's ``ModelTrainer``; a plain loop, not a TorchRL ``Trainer``).

:class:`WorldModelFitter` normalises the data once, runs minibatch epochs of
:class:`~torchrl_bmbrl.objectives.WorldModelLoss` with one Adam optimiser and gradient
clipping, and drives the model through its fitting protocol
(:class:`~torchrl_bmbrl.models.base.BayesianWorldModel`): ``before_fit`` (which rows train,
e.g. a Laplace validation split), ``fit_epoch`` (how an epoch draws its minibatches: a deep
ensemble gives every member its own permutation) and ``after_fit`` (e.g. fit the Laplace
posterior).
:meth:`BayesianWorldModel.fit <torchrl_bmbrl.models.base.BayesianWorldModel.fit>` is one run
of it.

Example:
    >>> import torch
    >>> from tensordict import TensorDict
    >>> from torchrl_bmbrl.models import DeepEnsemble
    >>> data = TensorDict({"observation": torch.randn(64, 3), "action": torch.randn(64, 1),
    ...                    ("next", "observation"): torch.randn(64, 3)}, [64])
    >>> fitter = WorldModelFitter(DeepEnsemble(3, 1, num_members=2, hidden_sizes=(8,)), lr=1e-3)
    >>> len(fitter.fit(data, epochs=3, batch_size=16, seed=0))
    3
"""

from __future__ import annotations

import logging
from typing import Sequence

import torch
from torch import nn

from torchrl_bmbrl.objectives.optim import make_adam
from torchrl_bmbrl.objectives.world_model import WorldModelLoss, check_train_noise

logger = logging.getLogger(__name__)


class WorldModelFitter:
    """Fits a Bayesian world model on transitions with :class:`~torchrl_bmbrl.objectives.WorldModelLoss`.

    Args:
        model: a :class:`~torchrl_bmbrl.models.base.BayesianWorldModel`.

    Keyword Args:
        lr: Adam learning rate.
        weight_decay: Adam weight decay.
        grad_clip: clip gradients by value (``None`` disables).
        train_noise: stds ``(state, action, target)`` of Gaussian noise added to every
            minibatch in normalised units, a regulariser (the authors' Panda runs: 0.002).

    Raises:
        ValueError: for a non-positive ``lr`` or bad ``train_noise``.
    """

    def __init__(self, model, *, lr: float = 1e-3, weight_decay: float = 0.0, grad_clip: float | None = 5.0,
                 train_noise: Sequence[float] = (0.0, 0.0, 0.0)):
        if not lr > 0:
            raise ValueError(f"lr={lr!r}: expected a positive learning rate.")
        self.model, self.lr, self.weight_decay, self.grad_clip = model, lr, weight_decay, grad_clip
        self.train_noise = check_train_noise(train_noise)
        self.optimizer = None
        self.loss_module: WorldModelLoss | None = None

    def step(self, loss: torch.Tensor) -> float:
        """One optimiser step on ``loss`` (clipped gradients); returns its value.

        Raises:
            FloatingPointError: on a non-finite loss, before any parameter changes.
        """
        if not torch.isfinite(loss):
            raise FloatingPointError(f"Non-finite training loss {loss.item()} in {type(self.model).__name__}.fit.")
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        if self.grad_clip is not None:
            nn.utils.clip_grad_value_(self.model.parameters(), self.grad_clip)
        self.optimizer.step()
        return loss.item()

    def fit(self, data, *, epochs: int, batch_size: int = 256, reinitialize: bool = False, seed: int | None = None,
            max_updates: int | None = None, min_updates: int | None = None) -> list[float]:
        """Fits the model's normaliser, then the model, on ``data``.

        Args:
            data: a TensorDict or a TorchRL replay buffer holding ``observation``, ``action``
                and ``("next", "observation")`` (the model's keys), batch dims first.

        Keyword Args:
            epochs: passes over the data.
            batch_size: minibatch size.
            max_updates: caps the passes at the whole epochs that fit in this many minibatch
                updates, at least one (``None``: ``epochs`` passes); the epochs run are
                ``len(returned losses)``.
            min_updates: raises the passes to the fewest whole epochs that hold at least this
                many minibatch updates (``None``: no floor), so that a small buffer is fitted
                as long as a large one; ``max_updates`` then caps the result.
            reinitialize: start from fresh weights (the authors' choice at every refit)
                instead of warm-starting from the current ones.
            seed: seeds every draw of the fit: the minibatch order, the re-initialisation,
                the training noise and the dropout masks (``None``: a seed drawn from torch's
                global generator).

        Returns:
            The mean training loss of each epoch.

        Raises:
            ValueError: on missing keys, wrong feature sizes, non-finite values, empty data
                or bad options.
        """
        if not isinstance(epochs, int) or epochs < 0:
            raise ValueError(f"epochs={epochs!r}: expected a non-negative integer.")
        if not isinstance(batch_size, int) or batch_size < 1:
            raise ValueError(f"batch_size={batch_size!r}: expected a positive integer.")
        if max_updates is not None and (not isinstance(max_updates, int) or max_updates < 1):
            raise ValueError(f"max_updates={max_updates!r}: expected a positive integer or None.")
        if min_updates is not None and (not isinstance(min_updates, int) or min_updates < 1):
            raise ValueError(f"min_updates={min_updates!r}: expected a positive integer or None.")
        model = self.model
        obs, act, next_obs = model.training_tensors(data)
        generator = torch.Generator()
        # No seed: a seed from torch's global generator, so torch.manual_seed still governs the fit.
        generator.manual_seed(int(torch.randint(2**62, ()).item()) if seed is None else seed)
        if reinitialize:
            init = torch.Generator(device=model.device)
            init.manual_seed(int(torch.randint(2**62, (), generator=generator)))
            model.reset_parameters(generator=init)
        model.normalizer.fit(torch.cat([obs, act], -1), next_obs - obs)
        x, t = model.normalized_batch(obs, act, next_obs)
        self.optimizer = make_adam(model.parameters(), lr=self.lr, weight_decay=self.weight_decay)
        model.train()
        plan = model.before_fit(x, t, generator=generator)
        x_train, t_train = (x, t) if plan.train_index is None else (x[plan.train_index], t[plan.train_index])
        # An epoch's updates as models.base.minibatches counts them (full batches, at least one).
        per_epoch = max(len(x_train) // batch_size, 1)
        if min_updates is not None:
            epochs = max(epochs, -(-min_updates // per_epoch))
        if max_updates is not None:
            epochs = min(epochs, max(1, max_updates // per_epoch))
        self.loss_module = WorldModelLoss(model, train_noise=self.train_noise, generator=generator)
        # The fit's forward draws (dropout masks) come from the fit's stream too.
        previous, model.sample_generator = model.sample_generator, torch.Generator(device=model.device)
        model.sample_generator.manual_seed(int(torch.randint(2**62, (), generator=generator)))
        try:
            losses = [
                model.fit_epoch(self, x_train, t_train, plan.context, batch_size=batch_size, generator=generator)
                for _ in range(epochs)
            ]
            model.after_fit(x, t, plan.context, generator=generator)
        finally:
            model.sample_generator = previous
        logger.debug("%s.fit: %d transitions, %d epochs, final loss %s", type(model).__name__, len(x), epochs, losses[-1:])
        return losses
