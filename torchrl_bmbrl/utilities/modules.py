"""Exploration utilities as TensorDict modules.

Each module reads a world model's predictions from a tensordict and writes one utility per
``(s, a)`` under ``out_key`` (default ``"utility"``) with shape ``[*batch, 1]``, the TorchRL
reward convention. The default keys are those the world models write:

* ``("prediction", "delta_loc")``: per-member/sample means of the normalised ``Δs``,
  ``[*batch, N, D]``;
* ``("prediction", "delta_var")``: their (aleatoric) variances, ``[*batch, N, D]``;
* ``("prediction", "delta_epistemic_cov")``: a closed-form epistemic covariance
  ``[*batch, D, D]`` (linearised Laplace ``J H⁻¹ Jᵀ``);
* ``("prediction", "delta_target")``: the normalised observed ``Δs``, ``[*batch, D]``.

Example:
    >>> import torch
    >>> from tensordict import TensorDict
    >>> from torchrl_bmbrl.utilities import make_utility
    >>> td = TensorDict(
    ...     {("prediction", "delta_loc"): torch.tensor([[[1.0, 0.0], [3.0, 0.0]]])},
    ...     batch_size=[1],
    ... )
    >>> make_utility("disagreement", squash=False)(td)["utility"]  # the raw utility
    tensor([[0.5000]])
"""

from __future__ import annotations

from typing import Literal, Sequence

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey

from torchrl_bmbrl.utilities import functional as F

__all__ = [
    "DELTA_EPISTEMIC_COV_KEY",
    "DELTA_LOC_KEY",
    "DELTA_TARGET_KEY",
    "DELTA_VAR_KEY",
    "UTILITY_KEY",
    "Disagreement",
    "GaussianEntropy",
    "JensenRenyiDivergence",
    "MutualInformation",
    "PredictionError",
    "UtilityModule",
    "make_utility",
    "utility_names",
]

DELTA_LOC_KEY: NestedKey = ("prediction", "delta_loc")
DELTA_VAR_KEY: NestedKey = ("prediction", "delta_var")
DELTA_EPISTEMIC_COV_KEY: NestedKey = ("prediction", "delta_epistemic_cov")
DELTA_TARGET_KEY: NestedKey = ("prediction", "delta_target")
UTILITY_KEY: NestedKey = "utility"


class UtilityModule(TensorDictModuleBase):
    """Base class: reads ``in_keys``, computes a ``[*batch]`` utility, writes ``[*batch, 1]``.

    Subclasses implement :meth:`compute`, which receives the entries of ``in_keys`` in order.

    Args:
        in_keys: the entries to read.

    Keyword Args:
        out_key: where to write the utility (default ``"utility"``).
        squash: write ``squash_scale · sigmoid(u / squash_temperature)`` instead of ``u``
            (default True: the authors' bounded reward for SAC, as every recipe runs it; see
            :func:`~torchrl_bmbrl.utilities.functional.squash`); False writes the raw ``u``
            (:meth:`compute`).
        squash_scale: the squash's upper bound (default 3.5).
        squash_temperature: the squash's input scale (default 100).

    Example:
        >>> from tensordict import TensorDict
        >>> class Range(UtilityModule):  # the spread of the member means, summed over features
        ...     def compute(self, loc):
        ...         return (loc.amax(-2) - loc.amin(-2)).sum(-1)
        >>> td = TensorDict({("prediction", "delta_loc"): torch.tensor([[[1.0, 0.0], [3.0, 0.0]]])}, [1])
        >>> Range([DELTA_LOC_KEY], squash=False)(td)["utility"]
        tensor([[2.]])
        >>> Range([DELTA_LOC_KEY])
        Range(in_keys=[('prediction', 'delta_loc')], out_keys=['utility'], squash(scale=3.5, temperature=100.0))
    """

    def __init__(
        self,
        in_keys: Sequence[NestedKey],
        *,
        out_key: NestedKey = UTILITY_KEY,
        squash: bool = True,
        squash_scale: float = 3.5,
        squash_temperature: float = 100.0,
    ) -> None:
        super().__init__()
        F.check_squash_args(scale=squash_scale, temperature=squash_temperature)
        self.in_keys = list(in_keys)
        self.out_keys = [out_key]
        self.squash = bool(squash)
        self.squash_scale = float(squash_scale)
        self.squash_temperature = float(squash_temperature)

    def compute(self, *inputs: torch.Tensor) -> torch.Tensor:
        """Returns the raw (unsquashed) utility ``[*batch]`` from the entries of ``in_keys``."""
        raise NotImplementedError

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Writes the utility of the predictions in ``tensordict`` under ``out_key``."""
        inputs = []
        for key in self.in_keys:
            value = tensordict.get(key, None)
            if value is None:
                raise KeyError(
                    f"{type(self).__name__} reads {key!r}, which the tensordict lacks (its "
                    f"keys: {sorted(map(str, tensordict.keys(True, True)))})."
                )
            inputs.append(value)
        utility = self.compute(*inputs)
        if self.squash:
            utility = F.squash(
                utility, scale=self.squash_scale, temperature=self.squash_temperature
            )
        tensordict.set(self.out_keys[0], utility.unsqueeze(-1))
        return tensordict

    #: The attributes :meth:`extra_repr` shows beside the keys and the squash.
    repr_options: tuple[str, ...] = ()

    def extra_repr(self) -> str:
        options = "".join(f", {name}={getattr(self, name)!r}" for name in self.repr_options)
        squash = (
            f"squash(scale={self.squash_scale}, temperature={self.squash_temperature})" if self.squash else "squash=False"
        )
        return f"in_keys={self.in_keys}, out_keys={self.out_keys}{options}, {squash}"

    def __repr__(self) -> str:
        # nn.Module's repr, which shows extra_repr: every option, the squash included.
        return f"{type(self).__name__}({self.extra_repr()})"


class JensenRenyiDivergence(UtilityModule):
    """MAX's Jensen–Rényi divergence (α = 2) of the predicted Gaussians, as a module.

    See :func:`~torchrl_bmbrl.utilities.functional.jensen_renyi_divergence`.

    Keyword Args:
        loc_key: the member means ``[*batch, N, D]``.
        var_key: the member variances ``[*batch, N, D]``.
        decay: MAX's variance shrinkage towards ``e^{max_logvar}`` (MAX: 0.1); None = off.
        max_logvar: the log-variance the shrinkage pulls towards (default −1).
        **kwargs: ``out_key`` and the squash options of :class:`UtilityModule`.

    Example:
        >>> from tensordict import TensorDict
        >>> td = TensorDict({("prediction", "delta_loc"): torch.zeros(3, 4, 2),
        ...                  ("prediction", "delta_var"): torch.ones(3, 4, 2)}, batch_size=[3])
        >>> JensenRenyiDivergence(decay=0.1)(td)["utility"].shape
        torch.Size([3, 1])
    """

    repr_options = ("decay", "max_logvar")

    def __init__(
        self,
        *,
        loc_key: NestedKey = DELTA_LOC_KEY,
        var_key: NestedKey = DELTA_VAR_KEY,
        decay: float | None = None,
        max_logvar: float = -1.0,
        **kwargs,
    ) -> None:
        super().__init__([loc_key, var_key], **kwargs)
        if decay is not None and not 0.0 <= decay <= 1.0:
            raise ValueError(f"decay={decay!r}, expected a value in [0, 1] or None.")
        self.decay = decay
        self.max_logvar = float(max_logvar)

    def compute(self, loc: torch.Tensor, var: torch.Tensor) -> torch.Tensor:
        return F.jensen_renyi_divergence(
            loc, var, decay=self.decay, max_logvar=self.max_logvar
        )


class GaussianEntropy(UtilityModule):
    """Entropy of the moment-matched predictive Gaussian (the paper's utility), as a module.

    See :func:`~torchrl_bmbrl.utilities.functional.gaussian_entropy`.

    Keyword Args:
        source: ``"samples"`` (default) moment-matches the members/samples at ``loc_key``;
            ``"covariance"`` uses the closed-form covariance at ``cov_key`` (linearised
            Laplace).
        covariance: ``"diagonal"`` (default, the authors') or ``"full"``.
        include_aleatoric: also read ``var_key`` and add the mean aleatoric variance.
        jitter: added to the diagonal before the log (default 1e-6).
        form: ``"entropy"`` (default, ``½ log|2πeΣ|``, with the diagonal covariance the
            authors' value before their squash) or ``"logdet"`` (``log|Σ|``, the paper's
            formula).
        unbiased: the samples' epistemic variance over ``N − 1`` (default, the authors') or ``N``.
        loc_key, var_key, cov_key: where to read the inputs.
        **kwargs: ``out_key`` and the squash options of :class:`UtilityModule`.

    Example:
        >>> from tensordict import TensorDict
        >>> cov = torch.eye(2).expand(3, 2, 2)
        >>> td = TensorDict({("prediction", "delta_epistemic_cov"): cov}, batch_size=[3])
        >>> mod = GaussianEntropy(source="covariance", form="logdet", jitter=0.0, squash=False)
        >>> mod(td)["utility"].squeeze(-1)
        tensor([0., 0., 0.])
    """

    repr_options = ("source", "covariance", "include_aleatoric", "jitter", "form", "unbiased")

    def __init__(
        self,
        *,
        source: Literal["samples", "covariance"] = "samples",
        covariance: Literal["diagonal", "full"] = "diagonal",
        include_aleatoric: bool = False,
        jitter: float = 1e-6,
        form: Literal["entropy", "logdet"] = "entropy",
        unbiased: bool = True,
        loc_key: NestedKey = DELTA_LOC_KEY,
        var_key: NestedKey = DELTA_VAR_KEY,
        cov_key: NestedKey = DELTA_EPISTEMIC_COV_KEY,
        **kwargs,
    ) -> None:
        _check_source(source, covariance)
        if form not in ("entropy", "logdet"):
            raise ValueError(f"form={form!r}, expected 'entropy' or 'logdet'.")
        if not jitter >= 0:
            raise ValueError(f"jitter={jitter!r}, expected a value >= 0.")
        in_keys = [loc_key if source == "samples" else cov_key]
        if include_aleatoric:
            in_keys.append(var_key)
        super().__init__(in_keys, **kwargs)
        self.source = source
        self.covariance = covariance
        self.include_aleatoric = bool(include_aleatoric)
        self.jitter = float(jitter)
        self.form = form
        self.unbiased = bool(unbiased)

    def compute(self, first: torch.Tensor, var: torch.Tensor | None = None) -> torch.Tensor:
        options = dict(
            var=var,
            covariance=self.covariance,
            include_aleatoric=self.include_aleatoric,
            jitter=self.jitter,
            form=self.form,
        )
        if self.source == "samples":
            return F.gaussian_entropy(first, unbiased=self.unbiased, **options)
        return F.gaussian_entropy(cov=first, **options)


class MutualInformation(UtilityModule):
    """BALD, the mutual information between the next state and the model, as a module: the
    epistemic variance relative to the noise each member predicts.

    See :func:`~torchrl_bmbrl.utilities.functional.mutual_information`.

    Keyword Args:
        source: ``"samples"`` (default) from the members/samples at ``loc_key``;
            ``"covariance"`` from the closed-form covariance at ``cov_key`` (linearised Laplace).
        covariance: ``"diagonal"`` (default) or ``"full"``.
        unbiased: the samples' epistemic variance over ``N − 1`` (default) or ``N``.
        loc_key, var_key, cov_key: where to read the inputs.
        **kwargs: ``out_key`` and the squash options of :class:`UtilityModule`.

    Example:
        >>> from tensordict import TensorDict
        >>> td = TensorDict({("prediction", "delta_loc"): torch.tensor([[[0.0], [2.0]]]),
        ...                  ("prediction", "delta_var"): torch.ones(1, 2, 1)}, batch_size=[1])
        >>> MutualInformation(squash=False)(td)["utility"]  # ½ log(1 + 2)
        tensor([[0.5493]])
    """

    repr_options = ("source", "covariance", "unbiased")

    def __init__(
        self,
        *,
        source: Literal["samples", "covariance"] = "samples",
        covariance: Literal["diagonal", "full"] = "diagonal",
        unbiased: bool = True,
        loc_key: NestedKey = DELTA_LOC_KEY,
        var_key: NestedKey = DELTA_VAR_KEY,
        cov_key: NestedKey = DELTA_EPISTEMIC_COV_KEY,
        **kwargs,
    ) -> None:
        _check_source(source, covariance)
        super().__init__([loc_key if source == "samples" else cov_key, var_key], **kwargs)
        self.source = source
        self.covariance = covariance
        self.unbiased = bool(unbiased)

    def compute(self, first: torch.Tensor, var: torch.Tensor) -> torch.Tensor:
        if self.source == "samples":
            return F.mutual_information(first, var, covariance=self.covariance, unbiased=self.unbiased)
        return F.mutual_information(var=var, cov=first, covariance=self.covariance)


class Disagreement(UtilityModule):
    """Ensemble disagreement ``mean_d Var_i μ_{i,d}`` (Pathak et al. 2019), as a module.

    See :func:`~torchrl_bmbrl.utilities.functional.disagreement`.

    Keyword Args:
        loc_key: the member means ``[*batch, N, D]``.
        **kwargs: ``out_key`` and the squash options of :class:`UtilityModule`.

    Example:
        >>> from tensordict import TensorDict
        >>> td = TensorDict({("prediction", "delta_loc"): torch.tensor([[[1.0, 0.0], [3.0, 0.0]]])}, [1])
        >>> Disagreement(squash=False)(td)["utility"]  # Var(1, 3) = 1 on the first feature, 0 on the second
        tensor([[0.5000]])
    """

    def __init__(self, *, loc_key: NestedKey = DELTA_LOC_KEY, **kwargs) -> None:
        super().__init__([loc_key], **kwargs)

    def compute(self, loc: torch.Tensor) -> torch.Tensor:
        return F.disagreement(loc)


class PredictionError(UtilityModule):
    """Squared error of the mean prediction against the observed ``Δs`` (PERX), as a module.

    See :func:`~torchrl_bmbrl.utilities.functional.prediction_error`. Reactive: the target
    exists only for real transitions.

    Keyword Args:
        loc_key: the member means ``[*batch, N, D]``.
        target_key: the normalised observed ``Δs`` ``[*batch, D]``.
        **kwargs: ``out_key`` and the squash options of :class:`UtilityModule`.

    Example:
        >>> from tensordict import TensorDict
        >>> td = TensorDict({("prediction", "delta_loc"): torch.tensor([[[1.0, 0.0], [3.0, 0.0]]]),
        ...                  ("prediction", "delta_target"): torch.tensor([[0.0, 1.0]])}, [1])
        >>> PredictionError(squash=False)(td)["utility"]  # mean (2, 0) against (0, 1)
        tensor([[5.]])
    """

    def __init__(
        self,
        *,
        loc_key: NestedKey = DELTA_LOC_KEY,
        target_key: NestedKey = DELTA_TARGET_KEY,
        **kwargs,
    ) -> None:
        super().__init__([loc_key, target_key], **kwargs)

    def compute(self, loc: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        return F.prediction_error(loc, target)


def _check_source(source: str, covariance: str) -> None:
    """The options of the utilities that read samples or a closed-form covariance."""
    if source not in ("samples", "covariance"):
        raise ValueError(f"source={source!r}, expected 'samples' or 'covariance'.")
    if covariance not in ("diagonal", "full"):
        raise ValueError(f"covariance={covariance!r}, expected 'diagonal' or 'full'.")


_UTILITIES: dict[str, type[UtilityModule]] = {
    "jrd": JensenRenyiDivergence,
    "entropy": GaussianEntropy,
    "mutual_information": MutualInformation,
    "disagreement": Disagreement,
    "prediction_error": PredictionError,
}


def utility_names() -> list[str]:
    """The names :func:`make_utility` accepts.

    Example:
        >>> utility_names()
        ['jrd', 'entropy', 'mutual_information', 'disagreement', 'prediction_error']
    """
    return list(_UTILITIES)


def make_utility(name: str, **kwargs) -> UtilityModule:
    """Builds a utility module by name.

    Args:
        name: ``"jrd"`` (:class:`JensenRenyiDivergence`), ``"entropy"``
            (:class:`GaussianEntropy`), ``"mutual_information"`` (:class:`MutualInformation`),
            ``"disagreement"`` (:class:`Disagreement`) or
            ``"prediction_error"`` (:class:`PredictionError`).
        **kwargs: keyword options of that class (keys, ``squash``, ...).

    Raises:
        ValueError: for an unknown name.

    Example:
        >>> make_utility("entropy", covariance="full", squash=True).in_keys
        [('prediction', 'delta_loc')]
    """
    try:
        cls = _UTILITIES[name]
    except KeyError:
        raise ValueError(
            f"Unknown utility {name!r}; expected one of {utility_names()}."
        ) from None
    return cls(**kwargs)
