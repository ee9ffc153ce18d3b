"""The authors' SAC objective pieces on top of TorchRL's: the actor regulariser and a fused soft update."""

from __future__ import annotations

import logging

import torch
from tensordict import TensorDictBase
from tensordict.utils import unravel_key_to_tuple
from torchrl.objectives import SACLoss, SoftUpdate

logger = logging.getLogger(__name__)


class ForeachSoftUpdate(SoftUpdate):
    """TorchRL's :class:`~torchrl.objectives.SoftUpdate` as one ``_foreach_lerp_`` over all
    target tensors (its per-tensor loop costs more than the arithmetic at small sizes); the
    same ``θ' ← θ' + (1 − eps)(θ − θ')``."""

    def step(self) -> None:
        if not self.initialized:
            raise RuntimeError("ForeachSoftUpdate must be initialized (init_()) before step().")
        if not hasattr(self, "_pairs"):
            for name in self._target_names:
                getattr(self.loss_module, name)
            keys = [unravel_key_to_tuple(key) for key in self._sources.keys(True, True)]
            self._pairs = (
                [self._targets.get((f"target_{key[0]}", *key[1:])).data for key in keys],
                [self._sources.get(key).data for key in keys],
            )
        torch._foreach_lerp_(*self._pairs, 1 - self.eps)


class PenalizedSACLoss(SACLoss):
    """TorchRL's :class:`~torchrl.objectives.SACLoss` with the authors' actor regulariser.

    The actor loss gains ``c · mean(tanh(μ)²) + c · mean(log σ²)``, where ``μ`` and ``σ`` are
    the tanh-Gaussian's pre-squash mean and std on the batch (MAX's SAC, ``c = 0.001``): it
    keeps the mean inside tanh's linear range and the log-std near 0 against the entropy
    bonus. They are read from the ``loc`` / ``scale`` entries that the actor's
    ``get_dist`` writes into the batch; ``action_penalty=0`` is TorchRL's loss.

    Keyword Args:
        action_penalty: ``c >= 0``.
        **kwargs: those of :class:`~torchrl.objectives.SACLoss`.
    """

    def __init__(self, *args, action_penalty: float = 0.0, **kwargs):
        super().__init__(*args, **kwargs)
        self.action_penalty = float(action_penalty)

    def actor_loss(self, tensordict: TensorDictBase):
        loss, metadata = super().actor_loss(tensordict)
        if self.action_penalty:
            loc, scale = tensordict.get("loc"), tensordict.get("scale")
            penalty = torch.tanh(loc).pow(2).mean() + scale.log().pow(2).mean()
            loss = loss + self.action_penalty * penalty
        return loss, metadata
