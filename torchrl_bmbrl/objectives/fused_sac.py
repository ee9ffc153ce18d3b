"""The SAC v1 loss of :func:`~torchrl_bmbrl.agents.sac.make_sac` in one pass over plain tensors.

TorchRL's :class:`~torchrl.objectives.SACLoss` v1 is the reference: this module reads *its*
parameters, temperature and keys and returns the same losses from the same random draws (the
suite compares both, update by update). It exists because, at the sizes the pipeline trains
(two hidden layers of 64, batches of 256), the loss module's TensorDict bookkeeping costs more
than its arithmetic (``benchmarks/sac_update.py``). What it saves:

- no TensorDict per sub-loss, no parameter swapping into modules, no ``vmap`` dispatch: each
  network is a chain of ``linear`` (the twin Q networks one ``baddbmm`` per layer on their
  stacked weights);
- the actor runs once: SACLoss v1 runs it twice on the same observations with the same
  (live, or detached live) weights, for the value target and for the actor loss; the two
  Gaussian draws stay separate and in SACLoss's order;
- the value target's critic pass keeps no graph, and the value estimator's unused actor pass
  on the next observation is skipped (it draws nothing: it runs in deterministic mode).

Example:
    >>> import torch
    >>> from torchrl.data import Bounded
    >>> from torchrl_bmbrl.agents.sac import SACConfig, make_sac
    >>> agent = make_sac(3, Bounded(-1.0, 1.0, shape=(2,)), config=SACConfig(hidden_sizes=(8, 8)))
    >>> fused = FusedSACv1Loss(agent.loss)
    >>> o, a = torch.randn(4, 3), torch.rand(4, 2) * 2 - 1
    >>> losses = fused(o, a, torch.randn(4), torch.randn(4, 3), torch.zeros(4, dtype=torch.bool))
    >>> sorted(losses)
    ['alpha', 'entropy', 'loss_actor', 'loss_alpha', 'loss_qvalue', 'loss_value']
"""

from __future__ import annotations

import math

import torch
from torch import nn
from torchrl.modules import MLP

__all__ = ["FusedSACv1Loss"]

_HALF_LOG_2PI = math.log(math.sqrt(2 * math.pi))
#: SACLoss's ``loss_function`` choices, mean-reduced.
_REGRESSION = {"l2": nn.functional.mse_loss, "l1": nn.functional.l1_loss, "smooth_l1": nn.functional.smooth_l1_loss}


def _layers(params) -> list[tuple[torch.Tensor, torch.Tensor]]:
    """The (weight, bias) pairs of an MLP's parameters, in layer order (a TensorDict keeps
    the module's registration order)."""
    leaves = list(params.values(True, True))
    if len(leaves) % 2:
        raise ValueError("FusedSACv1Loss: expected weight/bias pairs in the network's parameters.")
    return [(leaves[i], leaves[i + 1]) for i in range(0, len(leaves), 2)]


def _mlp(layers, x: torch.Tensor, activation: nn.Module) -> torch.Tensor:
    for i, (weight, bias) in enumerate(layers):
        x = nn.functional.linear(x, weight, bias)
        if i < len(layers) - 1:
            x = activation(x)
    return x


def _twin(layers, x: torch.Tensor, activation: nn.Module) -> torch.Tensor:
    """Stacked critics ``[N, out, in]`` on ``x`` of shape ``[N, rows, in]``: ``[N, rows]``."""
    for i, (weight, bias) in enumerate(layers):
        x = torch.baddbmm(bias.unsqueeze(-2), x, weight.transpose(-1, -2))
        if i < len(layers) - 1:
            x = activation(x)
    return x.squeeze(-1)


class FusedSACv1Loss(nn.Module):
    """SACLoss v1's forward (value network, no Q targets, fixed or tuned α) on plain tensors.

    Args:
        loss: the :class:`~torchrl_bmbrl.objectives.sac.PenalizedSACLoss` (or a ``SACLoss``)
            that :func:`~torchrl_bmbrl.agents.sac.make_sac` built with ``version=1``: MLP
            actor, critics and value network, ``delay_qvalue=False``, a TD(0) estimator.

    Raises:
        ValueError: for a loss this module does not reproduce (v2, Q targets, other networks).

    Example:
        >>> from tensordict import TensorDict
        >>> from torchrl.data import Bounded
        >>> from torchrl_bmbrl.agents.sac import SACConfig, make_sac
        >>> agent = make_sac(3, Bounded(-1.0, 1.0, shape=(2,)), config=SACConfig(hidden_sizes=(8, 8)))
        >>> o, a, r, o2 = torch.randn(4, 3), torch.rand(4, 2) * 2 - 1, torch.randn(4, 1), torch.randn(4, 3)
        >>> no = torch.zeros(4, 1, dtype=torch.bool)
        >>> batch = TensorDict({"observation": o, "action": a, ("next", "observation"): o2, ("next", "reward"): r,
        ...                     ("next", "terminated"): no, ("next", "done"): no}, [4])
        >>> from torchrl_bmbrl.seeding import as_default_generator, generator_of
        >>> with as_default_generator(generator_of(0)):  # the same draws for both: TorchRL's SACLoss, then the fused one
        ...     reference = agent.loss(batch)
        >>> with as_default_generator(generator_of(0)):
        ...     fused = FusedSACv1Loss(agent.loss)(o, a, r, o2, no)
        >>> all(torch.allclose(fused[key], reference[key]) for key in ("loss_actor", "loss_qvalue", "loss_value"))
        True
    """

    def __init__(self, loss):
        super().__init__()
        if getattr(loss, "_version", None) != 1 or loss.value_network_params is None:
            raise ValueError("FusedSACv1Loss: expected a SAC v1 loss (with a value network).")
        if loss.delay_qvalue:
            raise ValueError("FusedSACv1Loss: expected delay_qvalue=False (the authors' SAC v1).")
        actor_net = loss.actor_network.module[0].module
        mlps = [actor_net[0], loss.qvalue_network.module, loss.value_network.module]
        if not all(isinstance(m, MLP) for m in mlps):
            raise ValueError("FusedSACv1Loss: expected the MLP networks that make_sac builds.")
        self.__dict__["loss"] = loss  # not a submodule: its parameters are the loss's
        self.head = actor_net[1]
        self.activation = mlps[0][1]
        self.actor = _layers(loss.actor_network_params)
        self.critics = _layers(loss.qvalue_network_params)
        self.value = _layers(loss.value_network_params)
        self.value_target = _layers(loss.target_value_network_params)
        dist_kwargs = loss.actor_network.module[1].distribution_kwargs
        low, high = dist_kwargs["low"], dist_kwargs["high"]
        self.affine = bool((low != -1).any() or (high != 1).any())
        self.register_buffer("shift", (high + low) / 2, persistent=False)
        self.register_buffer("half_range", (high - low) / 2, persistent=False)
        self.action_penalty = getattr(loss, "action_penalty", 0.0)
        self.gamma = loss.value_estimator.gamma
        self._clamped_alpha = loss.min_log_alpha is not None or loss.max_log_alpha is not None

    def _sample(self, loc, scale, log_scale, two_var) -> tuple[torch.Tensor, torch.Tensor]:
        """TorchRL's ``TanhNormal.rsample_and_log_prob`` at these parameters (``two_var = 2σ²``)."""
        pre = loc + torch.empty_like(loc).normal_() * scale
        # As torch's Normal computes it: ``pre − loc`` is not ``noise · scale`` in float32 when
        # the scale is tiny (the authors' log-std starts at −9), and the two paths must agree.
        log_prob = -((pre - loc) ** 2) / two_var - log_scale - _HALF_LOG_2PI
        log_prob = log_prob - 2.0 * (math.log(2.0) - pre - nn.functional.softplus(-2.0 * pre))
        # TorchRL's safe tanh (tanh clamped inside ±1 so that atanh stays finite) without its
        # autograd.Function, whose Python dispatch costs more than the op here: the same
        # values, the same gradient wherever tanh does not saturate (|pre| < 7).
        squashed = torch.tanh(pre)
        lim = 1.0 - torch.finfo(pre.dtype).resolution
        action = squashed + (squashed.clamp(-lim, lim) - squashed).detach()
        if self.affine:
            action = self.shift + self.half_range * action
            log_prob = log_prob - self.half_range.abs().log()
        return action, log_prob.sum(-1)

    def forward(
        self,
        observation: torch.Tensor,
        action: torch.Tensor,
        reward: torch.Tensor,
        next_observation: torch.Tensor,
        terminated: torch.Tensor,
    ) -> dict[str, torch.Tensor]:
        """The losses of ``SACLoss.forward`` on one batch of ``B`` transitions.

        Args:
            observation, next_observation: ``[B, obs]``.
            action: ``[B, act]``.
            reward, terminated: ``[B]`` or ``[B, 1]``.

        Returns:
            ``loss_actor``, ``loss_qvalue``, ``loss_value``, ``loss_alpha``, ``alpha``,
            ``entropy``: scalars, the losses with their graphs.

        Raises:
            ValueError: for an odd ``B`` (each critic trains on one half, as in SACLoss v1).
        """
        loss, act = self.loss, self.activation
        regression = _REGRESSION[loss.loss_function]
        n = observation.shape[0]
        if n % 2:
            raise ValueError(f"FusedSACv1Loss: batch of {n} transitions, expected an even number.")
        alpha = loss._alpha if self._clamped_alpha else loss.log_alpha.detach().exp()
        with torch.no_grad():
            # TD(0), as SACLoss's estimator: r + γ V'(s'), no bootstrap past a termination.
            next_value = _mlp(self.value_target, next_observation, act).reshape(n)
            target = reward.reshape(n) + self.gamma * next_value.masked_fill(terminated.reshape(n), 0.0)
        halves = torch.cat([observation, action], -1).reshape(2, n // 2, -1)
        loss_qvalue = regression(_twin(self.critics, halves, act), target.reshape(2, n // 2))

        loc, scale = self.head(_mlp(self.actor, observation, act))
        log_scale, two_var = scale.log(), 2 * scale**2
        detached = [(w.detach(), b.detach()) for w, b in self.critics]
        copies = len(detached[0][0])
        # SACLoss draws the value target's action first (with detached actor weights), then the actor's.
        with torch.no_grad():
            action_v, log_prob_v = self._sample(loc, scale, log_scale, two_var)
            scored = torch.cat([observation, action_v], -1).expand(copies, -1, -1)
            value_target = _twin(detached, scored, act).min(0)[0] - alpha * log_prob_v
        action_pi, log_prob = self._sample(loc, scale, log_scale, two_var)
        scored = torch.cat([observation.detach(), action_pi], -1).expand(copies, -1, -1)
        min_q_pi = _twin(detached, scored, act).min(0)[0]
        loss_value = regression(_mlp(self.value, observation.detach(), act).squeeze(-1), value_target)
        loss_actor = (alpha * log_prob - min_q_pi).mean()
        if self.action_penalty:
            loss_actor = loss_actor + self.action_penalty * (torch.tanh(loc).square().mean() + log_scale.square().mean())
        return {
            "loss_actor": loss_actor,
            "loss_qvalue": loss_qvalue,
            "loss_value": loss_value,
            "loss_alpha": loss._alpha_loss(log_prob.detach()).mean(),
            "alpha": alpha,
            "entropy": -log_prob.detach().mean(),
        }
