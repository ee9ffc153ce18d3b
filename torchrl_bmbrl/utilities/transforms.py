"""TorchRL transforms on the reward of an imagined env: an exploration utility as the reward,
and a task reward penalised by the model's epistemic uncertainty."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey
from torchrl.data import Composite, TensorSpec, Unbounded
from torchrl.envs.transforms import Transform

from torchrl_bmbrl.utilities import functional as F
from torchrl_bmbrl.utilities.modules import DELTA_LOC_KEY

__all__ = ["UncertaintyPenalty", "UtilityReward"]


class UtilityReward(Transform):
    """Reward from an exploration utility of the model's predictions.

    On each step, runs ``utility`` (a module of :mod:`torchrl_bmbrl.utilities`, or any
    tensordict module with one out-key) on the step's output and writes the result under
    ``out_key``, replacing the environment's reward. Appended to an imagined environment
    whose observations carry the model's predictions (e.g. ``("prediction", "delta_loc")``;
    a :class:`~torchrl.envs.ModelBasedEnvBase` must declare them in its observation spec, or
    it drops them), it makes SAC maximise the utility. The reward spec becomes an
    :class:`~torchrl.data.Unbounded` of shape ``[*batch, 1]``; nothing is written at reset.

    Called directly (``transform(td)``, e.g. by a replay buffer), it reads the utility's
    inputs from ``td`` and writes ``out_key`` into the same ``td``: to relabel sampled
    transitions whose predictions sit at the root, use ``out_key=("next", "reward")``.
    The utility module's own out-key is not written to the data.

    Args:
        utility: the module that computes the utility, shape ``[*batch, 1]``.

    Keyword Args:
        out_key: the reward entry to write (default ``"reward"``). A key other than the
            env's reward (e.g. ``"utility_reward"``) is added next to it in the reward spec,
            for ``SACLoss.set_keys(reward=...)``.

    Raises:
        TypeError: if ``utility`` has no ``in_keys``/``out_keys``.
        ValueError: if ``utility`` does not have exactly one out-key.

    Example:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_bmbrl.utilities import UtilityReward, make_utility
        >>> t = UtilityReward(make_utility("disagreement", squash=False), out_key=("next", "reward"))
        >>> batch = TensorDict({("prediction", "delta_loc"): torch.tensor([[[1.0], [3.0]]])},
        ...                    batch_size=[1])
        >>> t(batch)["next", "reward"]
        tensor([[1.]])
    """

    def __init__(self, utility: TensorDictModuleBase, *, out_key: NestedKey = "reward") -> None:
        if not TensorDictModuleBase.is_tdmodule_compatible(utility):
            raise TypeError(
                f"utility must be a tensordict module with in_keys and out_keys, got "
                f"{type(utility).__name__}."
            )
        if len(utility.out_keys) != 1:
            raise ValueError(
                f"utility must write exactly one entry, got out_keys={utility.out_keys}."
            )
        super().__init__(in_keys=list(utility.in_keys), out_keys=[out_key])
        self.utility = utility

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        present = set(next_tensordict.keys(True, True))
        missing = [key for key in self.in_keys if key not in present]
        if missing:
            if self.missing_tolerance:
                return next_tensordict
            raise KeyError(
                f"{type(self).__name__}: the utility reads {missing}, missing from the "
                f"tensordict (keys: {sorted(map(str, present))})."
            )
        # A shallow selection, so the utility's own out-key does not leak into the data.
        inputs = next_tensordict.select(*self.in_keys)
        with F.without_finite_checks():
            value = self.utility(inputs).get(self.utility.out_keys[0])
        next_tensordict.set(self.out_keys[0], value)
        return next_tensordict

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Writes the utility of ``tensordict``'s predictions under ``out_key``, in place."""
        return self._call(tensordict)

    def transform_reward_spec(self, reward_spec: Composite) -> Composite:
        reward_key = self.out_keys[0]
        existing = reward_spec[reward_key] if reward_key in reward_spec.keys(True, True) else None
        parent = self.parent
        if parent is not None:
            shape, device = (*parent.batch_size, 1), parent.device
        elif existing is not None:
            shape, device = existing.shape, existing.device
        else:
            raise RuntimeError(
                f"{type(self).__name__} could not infer the shape of {reward_key!r}: no parent "
                "environment and no existing reward entry."
            )
        reward_spec[reward_key] = Unbounded(
            shape=shape, device=device, dtype=self._utility_dtype(existing)
        )
        return reward_spec

    def _utility_dtype(self, existing: TensorSpec | None) -> torch.dtype:
        # The utility has the dtype of the predictions it is computed from.
        parent = self.parent
        if parent is not None:
            observation_spec = parent.full_observation_spec
            for key in self.in_keys:
                if key in observation_spec.keys(True, True):
                    return observation_spec[key].dtype
        if existing is not None:
            return existing.dtype
        return torch.get_default_dtype()


class UncertaintyPenalty(Transform):
    """Subtracts ``penalty × u`` from each imagined step's reward, ``u`` the model's epistemic
    std (:func:`~torchrl_bmbrl.utilities.epistemic_std`) of the ``N`` predicted normalised
    state changes, as a planner's penalty (:func:`~torchrl_bmbrl.solvers.mpc.epistemic_std`).

    The pessimism of MOPO (Yu et al. 2020): a policy trained on a task reward inside the model
    is kept away from where the model does not know, the places the explorer seeks. Appended to
    a :class:`~torchrl_bmbrl.envs.BayesianModelEnv` that keeps its predictions.

    Args:
        penalty: ``λ >= 0``.

    Keyword Args:
        loc_key: the member means of the normalised state change ``[*batch, N, D]``.
        reward_key: the reward it lowers.

    Example:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> t = UncertaintyPenalty(0.5)
        >>> td = TensorDict({"reward": torch.ones(1, 1), ("prediction", "delta_loc"): torch.tensor([[[1.0], [3.0]]])}, [1])
        >>> t(td)["reward"]  # 1 - 0.5 * sqrt(1)
        tensor([[0.5000]])
    """

    def __init__(self, penalty: float, *, loc_key: NestedKey = DELTA_LOC_KEY, reward_key: NestedKey = "reward") -> None:
        if not penalty >= 0:
            raise ValueError(f"penalty={penalty!r}: expected a non-negative coefficient.")
        super().__init__(in_keys=[loc_key, reward_key], out_keys=[reward_key])
        self.penalty = float(penalty)

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        loc_key, reward_key = self.in_keys
        reward = next_tensordict.get(reward_key)
        uncertainty = F.epistemic_std(next_tensordict.get(loc_key))
        next_tensordict.set(reward_key, reward - self.penalty * uncertainty.reshape(reward.shape).to(reward.dtype))
        return next_tensordict

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Lowers ``tensordict``'s reward by the penalty of its predictions, in place."""
        return self._call(tensordict)

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        return tensordict_reset
