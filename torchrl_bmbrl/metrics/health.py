"""Health figures of a Bayesian world model and of the exploration reward it gives, at a refit.

Three questions an exploration run cannot answer from its coverage alone:

- **Does the posterior learn anything?** :meth:`~torchrl_bmbrl.models.base.BayesianWorldModel.posterior_shrinkage`:
  the posterior over the prior variance of the Bayesian weights (a subnetwork Laplace's), 1
  when the data leave the prior as it was.
- **How much of the predictive is epistemic?** :func:`epistemic_share`: the share of the
  predictive variance at the training inputs that the model attributes to itself rather than
  to noise. A utility that sees the whole predictive (the Gaussian entropy) mostly sees the
  noise when it is small.
- **Does the utility move the agent?** :func:`utility_spread` of the relabelled real data
  against SAC's :meth:`~torchrl_bmbrl.agents.sac.SACAgent.entropy_bonus`: a reward that varies
  across states far less than the bonus leaves a maximum-entropy policy.

Example:
    >>> from tensordict import TensorDict
    >>> from torchrl_bmbrl.models import DeepEnsemble
    >>> data = TensorDict({"observation": torch.randn(64, 3), "action": torch.randn(64, 1),
    ...                    ("next", "observation"): torch.randn(64, 3)}, [64])
    >>> model = DeepEnsemble(3, 1, num_members=3, hidden_sizes=(8,))
    >>> losses = model.fit(data, epochs=1)
    >>> figures = model_health(model, data)
    >>> sorted(figures), 0 < figures["epistemic_share"] < 1, math.isnan(figures["posterior_shrinkage"])
    (['epistemic_share', 'posterior_shrinkage'], True, True)
"""

from __future__ import annotations

import math

import torch
from tensordict import TensorDictBase

#: The columns :func:`model_health` and :func:`utility_health` write, and their printed names.
HEALTH_LABELS = {
    "posterior_shrinkage": "posterior/prior var", "epistemic_share": "epistemic share", "utility_std": "utility std",
    "entropy_bonus": "SAC entropy bonus", "utility_to_entropy": "std / |bonus|",
}
HEALTH_FIELDS = tuple(HEALTH_LABELS)
#: The training inputs :func:`model_health` evaluates at most (a random subset beyond).
HEALTH_INPUTS = 512
#: A posterior whose shrinkage is at least this is the prior, for the run's warning.
PRIOR_LIKE = 0.95


@torch.no_grad()
def epistemic_share(model, observation: torch.Tensor, action: torch.Tensor) -> float:
    """``Σ tr Σ_epi / Σ (tr Σ_epi + Σ σ²_ale)`` over the inputs, in the model's normalised units.

    The moments are the model's :meth:`~torchrl_bmbrl.models.base.BayesianWorldModel.predict_moments`
    (closed form for a linearised Laplace, moment-matched over the samples otherwise; sampled
    models draw from their ``sample_generator`` or torch's default generator).

    Args:
        model: a fitted world model.
        observation, action: ``[B, obs_dim]``, ``[B, action_dim]``.

    Example:
        >>> from torchrl_bmbrl.models import PredictiveMoments
        >>> class Fixed:  # epistemic variance 1 and noise variance 3 in each feature
        ...     def predict_moments(self, observation, action, normalized):
        ...         b = observation.shape[0]
        ...         return PredictiveMoments(loc=torch.zeros(b, 2), epistemic_cov=torch.eye(2).expand(b, 2, 2),
        ...                                  aleatoric_var=torch.full((b, 2), 3.0), batch_size=[b])
        >>> epistemic_share(Fixed(), torch.zeros(4, 2), torch.zeros(4, 1))
        0.25
    """
    moments = model.predict_moments(observation, action, normalized=True)
    epistemic = moments.epistemic_cov.diagonal(dim1=-2, dim2=-1).double().sum()
    total = epistemic + moments.aleatoric_var.double().sum()
    return (epistemic / total).item() if total > 0 else math.nan


def model_health(model, data: TensorDictBase, *, generator: torch.Generator | None = None) -> dict[str, float]:
    """``{"posterior_shrinkage", "epistemic_share"}`` of a fitted model on its training data.

    Args:
        model: a fitted world model.
        data: its training transitions (``observation``, ``action``); at most
            :data:`HEALTH_INPUTS` of them, drawn with ``generator``, are evaluated.

    Keyword Args:
        generator: the subset's draw (``None``: torch's default generator).

    Returns:
        The shrinkage (NaN for a model without a weight prior) and the epistemic share.

    Example:
        >>> from tensordict import TensorDict
        >>> from torchrl_bmbrl.models import DeepEnsemble
        >>> data = TensorDict({"observation": torch.randn(32, 3), "action": torch.randn(32, 1),
        ...                    ("next", "observation"): torch.randn(32, 3)}, [32])
        >>> model = DeepEnsemble(3, 1, num_members=2, hidden_sizes=(8,))
        >>> losses = model.fit(data, epochs=1, batch_size=16)
        >>> figures = model_health(model, data)
        >>> math.isnan(figures["posterior_shrinkage"]), 0 <= figures["epistemic_share"] <= 1
        (True, True)
    """
    n = len(data)
    if n > HEALTH_INPUTS:
        index = torch.randperm(n, generator=generator)[:HEALTH_INPUTS].to(data.device)
        data = data[index]
    shrinkage = model.posterior_shrinkage()
    return {
        "posterior_shrinkage": math.nan if shrinkage is None else shrinkage,
        "epistemic_share": epistemic_share(model, data["observation"], data["action"]),
    }


def utility_spread(relabelled: TensorDictBase) -> float:
    """The standard deviation of the utility over the real transitions (``("next", "reward")``
    of the relabelled data: what the agent's critic regresses on)."""
    reward = relabelled.get(("next", "reward")).double().reshape(-1)
    return reward.std().item() if reward.numel() > 1 else math.nan


def utility_health(relabelled: TensorDictBase, entropy_bonus: float | None) -> dict[str, float]:
    """``{"utility_std", "entropy_bonus", "utility_to_entropy"}``: the utility's spread over the
    real data, SAC's entropy bonus per step (NaN for an agent without one, a planner; negative
    for a narrow policy) and the spread over the bonus's size, ``utility_std / |entropy_bonus|``.

    Example:
        >>> from tensordict import TensorDict
        >>> data = TensorDict({("next", "reward"): torch.tensor([[1.0], [3.0]])}, [2])
        >>> utility_health(data, 0.5)
        {'utility_std': 1.414..., 'entropy_bonus': 0.5, 'utility_to_entropy': 2.828...}
    """
    spread = utility_spread(relabelled)
    bonus = math.nan if entropy_bonus is None else float(entropy_bonus)
    ratio = spread / abs(bonus) if bonus and math.isfinite(bonus) else math.nan
    return {"utility_std": spread, "entropy_bonus": bonus, "utility_to_entropy": ratio}
