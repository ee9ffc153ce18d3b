"""The typed schema of a run: one structured config per configurable object.

The dataclasses that describe an object carry a ``_target_`` (as TorchRL's
``torchrl/trainers/algorithms/configs``) and are built with :func:`hydra.utils.instantiate`
(see :mod:`torchrl_bmbrl.configs.factories`). The built-in model kinds, utilities and solver
kinds are registered on import (:mod:`torchrl_bmbrl.configs.registry`, as a user's are), which
stores them in Hydra's :class:`~hydra.core.config_store.ConfigStore` beside ``run_config`` (the
schema): the groups ``model/`` (``ensemble``, ``dropout``, ``laplace``) and ``utility/``
(``entropy``, ``jrd``, ``mutual_information``, ``disagreement``, ``prediction_error``).

Every dataclass checks itself as it is built (:class:`~torchrl_bmbrl.configs.checks.Checked`): the type of each field, then
its range and its consistency with the others, raising ``ValueError("field=value: expected
...")``. A recipe's section is built by OmegaConf (``OmegaConf.to_object``), and
:func:`~torchrl_bmbrl.configs.recipes.validate` adds the section's key to the message.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Dict, List, Mapping, Optional

from hydra.core.config_store import ConfigStore
from omegaconf import MISSING

from torchrl_bmbrl.agents.sac import SACConfig
from torchrl_bmbrl.configs import registry
from torchrl_bmbrl.configs.checks import Checked, bad, check_choice, check_device, check_non_negative, check_positive
from torchrl_bmbrl.models.propagation import PROPAGATIONS  # the one engine's modes, the imagined env's too
from torchrl_bmbrl.objectives.world_model import OBJECTIVES
from torchrl_bmbrl.trainers.in_model import PolicyConfig  # beside the training it configures, as SACConfig

MODES = ("active", "reactive", "random", "model_free")
EVALUATION_MODELS = ("method", "ensemble")
SCORES = ("mean", "sum_of_best")
_BUILDERS = "torchrl_bmbrl.configs.factories"


@dataclasses.dataclass
class TrainingNoise(Checked):
    """Gaussian noise added to each training minibatch, in normalised units (authors' Panda: 0.002)."""

    state: float = 0.0
    action: float = 0.0
    target: float = 0.0

    def check(self) -> None:
        check_non_negative(self, "state", "action", "target", what="a non-negative std")


@dataclasses.dataclass
class ModelConfig(Checked):
    """World model: which kind, its size, and how it is fitted (see :mod:`torchrl_bmbrl.models`).

    The fields every kind shares; :class:`EnsembleConfig`, :class:`DropoutConfig` and
    :class:`LaplaceConfig` add their own. ``kind`` names a registered kind
    (:func:`~torchrl_bmbrl.configs.registry.register_model_kind`) and its ``model/`` group
    option; ``_target_`` is what builds that kind and follows ``kind``
    (:func:`~torchrl_bmbrl.configs.recipes.bind_targets`).

    A recipe composes into :class:`AnyModelConfig` (every kind's fields, so one size preset such
    as ``scale=cpu`` fits every method), and the composed section is then narrowed to its kind's
    config (:func:`~torchrl_bmbrl.configs.recipes.narrow_models`): an ensemble's resolved config
    lists only ensemble fields, and ``exploration.model.kind=dropout`` switches the fields too.

    Example:
        >>> from hydra.utils import instantiate
        >>> model = instantiate(MODEL_CONFIGS["ensemble"], observation_dim=3, action_dim=2)
        >>> type(model).__name__, model.num_samples
        ('DeepEnsemble', 32)
    """

    _target_: str = f"{_BUILDERS}.laplace_model"
    kind: str = "laplace"
    num_samples: int = 32
    hidden_sizes: List[int] = dataclasses.field(default_factory=lambda: [512, 512, 512, 512])
    activation: str = "silu"
    # "authors": zero biases, Xavier-uniform (SiLU) or Kaiming-normal hidden layers, Xavier-normal
    # heads (their models.py); "torch": nn.Linear's default.
    init: str = "authors"
    # "nll": mean Gaussian NLL; "map" (Laplace only): summed NLL + Gaussian prior at the current
    # prior precision, the authors' LapMCRenyi objective.
    objective: str = "nll"
    epochs: int = 50
    # Caps a fit at the whole epochs that fit in this many minibatch updates (at least one
    # epoch); null: no cap. A size, not a schedule: it keeps a refit's cost flat as the buffer
    # grows (scale=cpu20k: 20 epochs up to ~5k transitions, 5 at 20k).
    max_updates: Optional[int] = None
    # Raises a fit to the fewest whole epochs that hold this many minibatch updates; null: none.
    # The evaluation sets it (evaluation.min_updates), so a small buffer's model is not underfitted.
    min_updates: Optional[int] = None
    batch_size: int = 256
    lr: float = 1e-3
    weight_decay: float = 0.0
    reinitialize: bool = True
    train_noise: TrainingNoise = dataclasses.field(default_factory=TrainingNoise)

    def check(self) -> None:
        from torchrl_bmbrl.models.networks import ACTIVATIONS, INITS

        check_choice(self, "kind", MODEL_KINDS)
        model = registry.model_kind(self.kind).model
        if self.num_samples < 2:
            bad("num_samples", self.num_samples, "N >= 2 members/samples")
        if not self.hidden_sizes or min(self.hidden_sizes) < 1:
            bad("hidden_sizes", list(self.hidden_sizes), "a non-empty list of positive widths")
        if self.activation.lower() not in ACTIVATIONS:
            bad("activation", self.activation, f"one of {sorted(ACTIVATIONS)}")
        check_choice(self, "init", INITS)
        check_choice(self, "objective", OBJECTIVES)
        if self.objective not in model.objectives:
            bad("objective", self.objective, f"one of {model.objectives}, the objectives of kind={self.kind!r} ({model.__name__})")
        check_non_negative(self, "epochs")
        if self.max_updates is not None and self.max_updates < 1:
            bad("max_updates", self.max_updates, "a positive integer or null")
        if self.min_updates is not None and self.min_updates < 1:
            bad("min_updates", self.min_updates, "a positive integer or null")
        check_positive(self, "batch_size")
        check_positive(self, "lr", what="a positive learning rate")
        check_non_negative(self, "weight_decay", what="a non-negative coefficient")


@dataclasses.dataclass
class EnsembleConfig(ModelConfig):
    """A :class:`~torchrl_bmbrl.models.DeepEnsemble` of ``num_samples`` members (``model=ensemble``).

    Example:
        >>> from hydra.utils import instantiate
        >>> model = instantiate(EnsembleConfig(num_samples=4, hidden_sizes=[8]), observation_dim=3, action_dim=1)
        >>> type(model).__name__, model.num_members
        ('DeepEnsemble', 4)
    """

    _target_: str = f"{_BUILDERS}.ensemble_model"
    kind: str = "ensemble"


@dataclasses.dataclass
class DropoutConfig(ModelConfig):
    """An :class:`~torchrl_bmbrl.models.MCDropout` network (``model=dropout``).

    Example:
        >>> from hydra.utils import instantiate
        >>> model = instantiate(DropoutConfig(num_samples=4, hidden_sizes=[8]), observation_dim=3, action_dim=1)
        >>> type(model).__name__, model.num_samples
        ('MCDropout', 4)
        >>> DropoutConfig(dropout=1.0)
        Traceback (most recent call last):
            ...
        ValueError: dropout=1.0: expected a probability in [0, 1).
    """

    _target_: str = f"{_BUILDERS}.dropout_model"
    kind: str = "dropout"
    dropout: float = 0.25
    # 1-based hidden layer the dropout follows; null: the third (the authors' 0-based index 2
    # of four layers), or the last of fewer.
    dropout_after: Optional[int] = None

    def check(self) -> None:
        super().check()
        if not 0 <= self.dropout < 1:
            bad("dropout", self.dropout, "a probability in [0, 1)")
        if self.dropout_after is not None and not 1 <= self.dropout_after <= len(self.hidden_sizes):
            bad("dropout_after", self.dropout_after, f"a hidden layer index in [1, {len(self.hidden_sizes)}] (or null)")


@dataclasses.dataclass
class LaplaceConfig(ModelConfig):
    """A :class:`~torchrl_bmbrl.models.laplace.SubnetLaplace` (``model=laplace``).

    Example:
        >>> from hydra.utils import instantiate
        >>> config = LaplaceConfig(num_samples=4, hidden_sizes=[8], subnet_size=10)
        >>> model = instantiate(config, observation_dim=3, action_dim=1)
        >>> type(model).__name__, model.subnet_size, model.posterior_fitted  # the posterior comes with a fit
        ('SubnetLaplace', 10, False)
    """

    _target_: str = f"{_BUILDERS}.laplace_model"
    kind: str = "laplace"
    subnet_size: int = 1000
    subnet_selection: str = "magnitude"
    prior_precision: str = "marglik"  # "marglik", "validation" or a number
    noise_multiplier: float = 1.0  # the authors' Laplace recipes widen the posterior with 5.0
    # Where every marginal-likelihood fit starts (authors: log λ = log σ = 1, i.e. e and e), and
    # whether a refit starts from the values the previous one found instead.
    marglik_prior_init: float = 2.718281828459045
    marglik_noise_init: float = 2.718281828459045
    marglik_carry_over: bool = False
    # The Laplace model's carried (λ, σ) before its first fit (authors: prior 5, noise 1). After
    # each fit they become the fitted λ and noise_multiplier · σ, and feed the MAP prior, the
    # variance head's log σ² offset, the next refit and the evaluation model.
    prior_precision_init: float = 5.0
    noise_std_init: float = 1.0
    carry_hyperparameters: bool = True
    variance_offset: bool = True
    predictive: str = "mc"

    def check(self) -> None:
        from torchrl_bmbrl.models.laplace.selection import SELECTIONS

        super().check()
        check_positive(self, "subnet_size")
        check_choice(self, "subnet_selection", SELECTIONS)
        if self.prior_precision not in ("marglik", "validation"):
            try:
                float(self.prior_precision)
            except ValueError:
                bad("prior_precision", self.prior_precision, "'marglik', 'validation' or a number")
        check_positive(self, "noise_multiplier", what="a positive factor")
        check_positive(self, "marglik_prior_init", "prior_precision_init", what="a positive prior precision")
        check_positive(self, "marglik_noise_init", "noise_std_init", what="a positive noise std")
        check_choice(self, "predictive", ("mc", "linearized"))


@dataclasses.dataclass
class AnyModelConfig(LaplaceConfig, DropoutConfig):
    """Every built-in kind's fields: what a recipe's model section composes into, before it is
    narrowed to its kind's config (and what a calibration model holds). A registered kind with
    fields of its own extends it (:func:`model_union`)."""


class _Registered(Mapping):
    # A live, read-only view of what a registry holds per name (the names stay importable).
    def __init__(self, entries, get):
        self._entries, self._get = entries, get

    def __getitem__(self, name):
        return self._get(self._entries()[name])

    def __contains__(self, name):
        return name in self._entries()

    def __iter__(self):
        return iter(self._entries())

    def __len__(self):
        return len(self._entries())

    def __repr__(self):
        return repr(dict(self))


def model_union() -> type:
    """The config a recipe's model section composes into: :class:`AnyModelConfig`, plus the
    fields of any registered kind that it lacks (:func:`~torchrl_bmbrl.configs.registry.union_of`).

    Example:
        >>> model_union() is AnyModelConfig  # the built-in kinds add no field to it
        True
    """
    return registry.union_of(AnyModelConfig, registry.model_kinds())


#: kind -> its config class (the registered model kinds).
MODEL_KINDS: Mapping[str, type] = _Registered(registry.model_kinds, lambda kind: kind.config)


def kind_fields(kind: str) -> set[str]:
    """The fields of a ``kind`` model section (every kind's for an unknown kind)."""
    return {f.name for f in dataclasses.fields(MODEL_KINDS.get(kind, model_union()))}


@dataclasses.dataclass
class UtilityConfig(Checked):
    """Exploration utility (see :mod:`torchrl_bmbrl.utilities`), built for a model with
    ``instantiate(cfg, model=model)``.

    ``name`` names a registered utility (:func:`~torchrl_bmbrl.configs.registry.register_utility`)
    and its ``utility/`` group option; ``_target_`` is its builder and follows ``name``
    (:func:`~torchrl_bmbrl.configs.recipes.bind_targets`).

    Example:
        >>> from hydra.utils import instantiate
        >>> from torchrl_bmbrl.models import DeepEnsemble
        >>> model = DeepEnsemble(3, 1, num_members=2, hidden_sizes=(8,))
        >>> instantiate(UtilityConfig(squash=False), model=model)  # name="entropy", the default
        GaussianEntropy(in_keys=[('prediction', 'delta_loc')], out_keys=['utility'], source='samples',
                        covariance='diagonal', include_aleatoric=False, jitter=1e-06, form='entropy', unbiased=True,
                        squash=False)
        >>> type(instantiate(UTILITY_CONFIGS["jrd"], model=model)).__name__  # the utility/ group's node
        'JensenRenyiDivergence'
    """

    _target_: str = f"{_BUILDERS}.entropy_utility"
    name: str = "entropy"
    squash: bool = True
    # The squash u -> squash_scale · sigmoid(u / squash_temperature) (authors: 3.5, 100).
    squash_scale: float = 3.5
    squash_temperature: float = 100.0
    covariance: str = "diagonal"
    decay: Optional[float] = None
    # prediction_error only: "state" is the authors' PERX error (next state normalised with the
    # state std); "delta" normalises the state change as the models' targets are.
    error_space: str = "state"

    def check(self) -> None:
        self.check_name()
        check_positive(self, "squash_scale", "squash_temperature", what="a positive number")
        check_choice(self, "covariance", ("diagonal", "full"))
        if self.decay is not None and not 0.0 <= self.decay <= 1.0:
            bad("decay", self.decay, "a value in [0, 1] or null")
        check_choice(self, "error_space", ("state", "delta"))

    def check_name(self) -> None:
        """Raises :func:`bad` unless ``name`` is a utility this section may build."""
        check_choice(self, "name", UTILITY_CONFIGS)


@dataclasses.dataclass
class ExplorationConfig(Checked):
    """The exploration pipeline: warm-up, then refit / re-plan / act every ``replan_every`` steps.

    Example:
        >>> exploration = ExplorationConfig(steps=500, warmup_steps=100)
        >>> exploration.model.kind, exploration.utility.name, exploration.planner
        ('laplace', 'entropy', 'sac')
        >>> ExplorationConfig(steps=100, warmup_steps=200)
        Traceback (most recent call last):
            ...
        ValueError: warmup_steps=200: expected between 0 and exploration.steps=100.
    """

    mode: str = "active"
    steps: int = 20_000
    warmup_steps: int = 256
    replan_every: int = 25
    save_every: int = 1000
    episode_length: int = 100
    observation_noise: float = 0.02
    fsync: bool = False  # also survive a power cut (each real step waits for the disk)
    # Real steps that may return a non-finite observation or reward (a simulator that blew up):
    # each is refused before it is logged, and the episode starts again from a reset. One more
    # stops the run with EnvironmentFaultLimitError (docs/reliability.md).
    max_env_faults: int = 10
    # The real env's actions: the policy's deterministic mean (the authors') or samples of it.
    deploy: str = "deterministic"
    model: ModelConfig = dataclasses.field(default_factory=lambda: model_union()())
    utility: UtilityConfig = dataclasses.field(default_factory=UtilityConfig)
    # How the explorer acts after the warm-up: "sac", a fresh SAC agent trained in the model on
    # the utility (`policy`, the authors'); "mpc", model-predictive control that maximises the
    # utility over the horizon from the current real state (`mpc`'s settings; no policy trains).
    planner: str = "sac"
    mpc: MPCSolverConfig = dataclasses.field(default_factory=lambda: MPCSolverConfig())
    policy: PolicyConfig = dataclasses.field(default_factory=PolicyConfig)

    def check(self) -> None:
        check_choice(self, "mode", MODES)
        check_positive(self, "steps", what="a positive number of real steps")
        if self.mode != "model_free" and not 0 <= self.warmup_steps <= self.steps:
            bad("warmup_steps", self.warmup_steps, f"between 0 and exploration.steps={self.steps}")
        if self.mode in ("active", "reactive") and self.warmup_steps < 2:
            bad("warmup_steps", self.warmup_steps, "at least 2 random steps before the first model fit")
        check_positive(self, "replan_every", "save_every", "episode_length")
        check_choice(self, "deploy", ("deterministic", "stochastic"))
        check_non_negative(self, "observation_noise", what="a non-negative std")
        check_non_negative(self, "max_env_faults", what="a non-negative number of refused real steps (0: the first one stops the run)")
        if self.utility.name == "prediction_error" and self.mode == "active":
            bad("mode", self.mode, "'reactive' for the prediction_error utility (it needs the true next state)")
        check_choice(self, "planner", ("sac", "mpc"))
        if self.planner == "mpc" and self.mode == "reactive":
            bad("planner", self.planner,
                "'sac' with exploration.mode='reactive' (the planner imagines; a reactive utility needs the true next state)")
        if self.mpc.backend != "fast":
            # The exploring plan scores the utility in the library's own loop; TorchRL's planners
            # take an env's reward, and this option was silently ignored before it was refused.
            bad("mpc.backend", self.mpc.backend, "'fast' for the exploring planner (backend='torchrl' is a task solver's option)")
        if self.mpc.terminal_value != "none":
            # The exploring planner maximises the utility; a task critic's value does not belong to it.
            bad("mpc.terminal_value", self.mpc.terminal_value, "'none' for the exploring planner (a task solver's option)")
        if self.planner == "mpc":
            check_plan_model(self.mpc, self.model, "mpc", "exploration.model")
            if self.mpc.penalty and self.mpc.uncertainty != "members":
                # The particles' spread is of a task plan's rewards and states; the exploring plan's reward is the utility.
                bad("mpc.uncertainty", self.mpc.uncertainty, "'members' for the exploring planner")


#: How an MPC planner turns scored candidates into the next sampling distribution.
PLANNERS = ("cem", "mppi")
#: What an MPC penalty measures (:func:`torchrl_bmbrl.solvers.mpc.imagined_returns`).
UNCERTAINTIES = ("members", "particles", "reward")
#: Where an MPC task solver's terminal value (and its policy prior's actor) comes from
#: (:class:`~torchrl_bmbrl.solvers.MPCSolver`): none, the in-model SAC agent of ``evaluation.policy``,
#: or an IQL agent trained offline on the relabelled real data (``kind: offline``'s, at its defaults).
TERMINAL_VALUES = ("none", "sac_in_model", "offline")


def check_mpc_options(*, planner, horizon, candidates, iterations, elites, init_std, min_std, momentum, noise_beta,
                      keep_elites, temperature, propagation, particles, penalty, uncertainty, discount=1.0,
                      prior_candidates=0) -> None:
    """Raises ``ValueError`` naming the first bad MPC option."""
    if planner not in PLANNERS:
        bad("planner", planner, f"one of {PLANNERS}")
    if propagation not in PROPAGATIONS:
        bad("propagation", propagation, f"one of {PROPAGATIONS}")
    for name, value in (("horizon", horizon), ("candidates", candidates), ("iterations", iterations),
                        ("elites", elites), ("particles", particles)):
        if not isinstance(value, int) or value < 1:
            bad(name, value, "a positive integer")
    if elites > candidates or (planner == "cem" and elites < 2):
        bad("elites", elites, f"between 2 and candidates={candidates}")
    if not init_std > 0:
        bad("init_std", init_std, "a positive std (in half action ranges)")
    if not min_std >= 0:
        bad("min_std", min_std, "a non-negative std")
    if not 0 <= momentum < 1:
        bad("momentum", momentum, "a weight in [0, 1)")
    if not noise_beta >= 0:
        bad("noise_beta", noise_beta, "a non-negative spectral exponent")
    if not 0 <= keep_elites <= 1:
        bad("keep_elites", keep_elites, "a fraction in [0, 1]")
    if not (temperature > 0 and math.isfinite(temperature)):
        bad("temperature", temperature, "a positive finite inverse temperature")
    if not penalty >= 0:
        bad("penalty", penalty, "a non-negative coefficient")
    if uncertainty not in UNCERTAINTIES:
        bad("uncertainty", uncertainty, f"one of {UNCERTAINTIES}")
    if uncertainty != "members" and (propagation != "ts_inf" or particles < 2):
        bad("uncertainty", uncertainty, f"'members' with propagation={propagation!r} and particles={particles} "
            f"({uncertainty!r} measures the spread of a candidate's TS-inf particles: propagation='ts_inf', particles >= 2)")
    if isinstance(discount, bool) or not (isinstance(discount, (int, float)) and 0 < discount <= 1):
        bad("discount", discount, "a discount factor in (0, 1]")
    # The kept elites take the population's first places, the prior candidates its last.
    kept = max(1, int(keep_elites * elites)) if keep_elites else 0
    if isinstance(prior_candidates, bool) or not isinstance(prior_candidates, int) or not 0 <= prior_candidates <= candidates - kept - 1:
        bad("prior_candidates", prior_candidates,
            f"an integer in [0, {candidates - kept - 1}] (candidates={candidates}, less {kept} kept elites and one sampled)")


#: The MPC solver's backends: the library's loop, TorchRL's CEM / MPPI planners, TorchRL's TD-MPC2 planner.
MPC_BACKENDS = ("fast", "torchrl", "tdmpc2")


def check_mpc_backend(backend: str, options) -> None:
    """Raises ``ValueError`` naming an MPC option that ``backend`` does not have."""
    if backend not in MPC_BACKENDS:
        raise ValueError(f"backend={backend!r}: expected one of {MPC_BACKENDS}.")
    if backend == "tdmpc2":
        # TorchRL's TD-MPC2 planner keeps one latent per candidate (the predictive mean), weighs
        # its elites by softmax(temperature x score) and carries its warm start; the rest is the
        # fast loop's alone.
        own = {"planner": "mppi", "propagation": "mean", "particles": 1, "penalty": 0.0, "momentum": 0.0,
               "noise_beta": 0.0, "keep_elites": 0.0, "warm_start": True}
        for name, value in own.items():
            if options.get(name, value) != value:
                raise ValueError(f"{name}={options[name]!r} with backend='tdmpc2': expected {value!r} "
                                 "(TorchRL's TD-MPC2 planner has no other; backend='fast' has).")
    if backend == "torchrl":
        # TorchRL's planners roll out one particle per candidate and take a penalty from every
        # member (UncertaintyPenalty); the iCEM refinements are the fast loop's alone.
        fast_only = {"particles": 1, "uncertainty": "members", "momentum": 0.0, "noise_beta": 0.0, "keep_elites": 0.0,
                     "discount": 1.0, "prior_candidates": 0, "terminal_value": "none"}
        for name, value in fast_only.items():
            if options.get(name, value) != value:
                raise ValueError(f"{name}={options[name]!r} with backend='torchrl': expected {value!r} "
                                 "(TorchRL's planners have no such option; backend='fast' has).")


def holds_draws(model: ModelConfig) -> bool:
    """Whether the model a config section builds keeps its samples between forwards (ensemble
    members, Laplace MC's posterior samples): what TS∞ propagation needs. The model class of
    the section's kind answers (:meth:`~torchrl_bmbrl.models.BayesianWorldModel.holds_draws`,
    the rule its models' :meth:`~torchrl_bmbrl.models.BayesianWorldModel.can_hold_draws` follow).

    Example:
        >>> holds_draws(LaplaceConfig(predictive="mc")), holds_draws(LaplaceConfig(predictive="linearized"))
        (True, False)
    """
    return registry.model_kind(model.kind).model.holds_draws(model)


def check_plan_model(solver, model: ModelConfig, key: str, model_key: str, hint: str = "") -> None:
    """TS∞ holds one member or posterior sample per particle for a whole plan: refused, before
    any run, for a model whose samples are drawn anew at every forward."""
    if solver.propagation == "ts_inf" and not holds_draws(model):
        bad(f"{key}.propagation", "ts_inf",
            f"'mean', 'moments' or 'ts1' for the model of {model_key} ({model.kind}"
            + (f", predictive={model.predictive!r}" if "predictive" in kind_fields(model.kind) else "")
            + f"), whose samples are drawn anew at every forward{hint}")


@dataclasses.dataclass
class SolverConfig(Checked):
    """How a task is solved from the fitted evaluation model (``evaluation.solver``).

    ``kind`` picks a registered solver (:func:`~torchrl_bmbrl.configs.registry.register_solver`)
    and its fields, as a model section's ``kind`` does: :class:`SACSolverConfig` (``sac``, the
    authors'), :class:`MPCSolverConfig` (``mpc``) or :class:`OfflineSolverConfig` (``offline``,
    no model). A
    recipe composes into :class:`AnySolverConfig` (every kind's fields), which is then narrowed
    to the kind's config. Each config checks its own values when it is built.
    """

    kind: str = "sac"

    def check(self) -> None:
        check_choice(self, "kind", SOLVER_KINDS)


@dataclasses.dataclass
class SACSolverConfig(SolverConfig):
    """``kind: sac``: a fresh SAC task agent per real episode trained in the model, as
    ``evaluation.policy`` says (:class:`~torchrl_bmbrl.solvers.SACSolver`).

    Example:
        >>> SACSolverConfig(penalty=1.0)
        SACSolverConfig(kind='sac', penalty=1.0)
        >>> SACSolverConfig(penalty=-1.0)
        Traceback (most recent call last):
            ...
        ValueError: penalty=-1.0: expected a non-negative coefficient.
    """

    kind: str = "sac"
    # The imagined reward minus penalty x the model's epistemic std (MOPO); 0: the authors'.
    penalty: float = 0.0

    def check(self) -> None:
        super().check()
        check_non_negative(self, "penalty", what="a non-negative coefficient")


@dataclasses.dataclass
class MPCSolverConfig(SolverConfig):
    """``kind: mpc``: model-predictive control in the fitted model, re-planning at every real
    step (:class:`~torchrl_bmbrl.solvers.MPCPolicy`; its docstring says what each field does).

    Example:
        >>> solver = MPCSolverConfig(planner="mppi", horizon=10)
        >>> solver.kind, solver.candidates, solver.propagation
        ('mpc', 300, 'ts_inf')
        >>> MPCSolverConfig(elites=400)
        Traceback (most recent call last):
            ...
        ValueError: elites=400: expected between 2 and candidates=300.
    """

    kind: str = "mpc"
    # "fast": the library's tensor loop; "torchrl": TorchRL's CEMPlanner / MPPIPlanner over the
    # batch-free imagined env (no warm start, no std floor); "tdmpc2": TorchRL's TdMpc2Planner over
    # the model's predictive mean (planner: mppi, propagation: mean, no penalty).
    backend: str = "fast"
    planner: str = "cem"  # "cem" or "mppi"
    horizon: int = 20
    candidates: int = 300
    iterations: int = 5
    elites: int = 30
    init_std: float = 0.5  # in half action ranges
    min_std: float = 0.05
    momentum: float = 0.0  # iCEM: 0.1
    noise_beta: float = 0.0  # iCEM's coloured noise: 2-2.5
    keep_elites: float = 0.0  # iCEM: 0.3
    temperature: float = 1.0  # MPPI
    propagation: str = "ts_inf"  # "ts1", "ts_inf", "mean" or "moments"
    particles: int = 1
    penalty: float = 0.0  # reward - penalty x epistemic std
    # The std the penalty weighs: "members" (every member predicts every particle, MOPO's) or
    # "particles" (the spread of each candidate's TS-inf particles' states; no extra prediction)
    # or "reward" (the spread of their rewards, in reward units; no extra prediction).
    uncertainty: str = "members"
    warm_start: bool = True
    # Opt-in (the defaults leave the planner as it was). The score of a candidate gains
    # discount^H x V(s_H): "none"; "sac_in_model", the Q(s, pi(s)) of an in-model SAC agent
    # trained per real episode as `kind: sac` trains it (`evaluation.policy`), kept for its critic;
    # or "offline", the V(s) of IQL trained on the relabelled real data (off-policy, as LOOP's).
    terminal_value: str = "none"
    discount: float = 1.0  # gamma of the imagined return (1: the plain sum)
    # Candidates that are the terminal value's actor's own imagined trajectories (TD-MPC2: 24 of 512).
    prior_candidates: int = 0

    def check(self) -> None:
        super().check()
        options = {f.name: getattr(self, f.name) for f in dataclasses.fields(MPCSolverConfig)}
        check_mpc_backend(self.backend, options)
        check_choice(self, "terminal_value", TERMINAL_VALUES)
        check_mpc_options(**{k: v for k, v in options.items() if k not in ("kind", "backend", "warm_start", "terminal_value")})
        if self.prior_candidates and self.terminal_value == "none":
            bad("prior_candidates", self.prior_candidates,
                "0 with terminal_value='none' (the prior candidates are the rollouts of the terminal value's actor: "
                "terminal_value='sac_in_model' or 'offline' has one)")


@dataclasses.dataclass
class OfflineSolverConfig(SolverConfig):
    """``kind: offline``: no model, IQL trained offline on the real data relabelled by the task
    (ExORL's yardstick of a dataset; :class:`~torchrl_bmbrl.solvers.OfflineSolver`, whose
    docstring says what each field does).

    Its discount and inverse temperature are ``gamma`` and ``beta``, not the ``discount`` and
    ``temperature`` of ``kind: mpc``: a recipe's solver section composes every kind's fields
    into one (:class:`AnySolverConfig`), where one name has one default.
    """

    kind: str = "offline"
    updates: int = 3000
    batch_size: int = 256
    lr: float = 3e-4
    hidden_sizes: List[int] = dataclasses.field(default_factory=lambda: [256, 256])
    expectile: float = 0.7  # IQL's MuJoCo setting
    beta: float = 3.0  # IQL's MuJoCo setting (TorchRL's IQLLoss `temperature`)
    gamma: float = 0.99
    tau: float = 0.005

    def __post_init__(self):
        if isinstance(self.hidden_sizes, tuple):
            self.hidden_sizes = list(self.hidden_sizes)
        super().__post_init__()

    def check(self) -> None:
        super().check()
        check_positive(self, "updates", "batch_size", what="a positive integer")
        check_positive(self, "lr", what="a positive learning rate")
        if not self.hidden_sizes or min(self.hidden_sizes) < 1:
            bad("hidden_sizes", list(self.hidden_sizes), "a non-empty list of positive widths")
        if not 0.5 <= self.expectile < 1:
            bad("expectile", self.expectile, "in [0.5, 1) (0.5: the data's mean value; IQL's MuJoCo setting: 0.7)")
        check_positive(self, "beta", what="a positive inverse temperature (IQL's MuJoCo setting: 3)")
        if not 0 <= self.gamma < 1:
            bad("gamma", self.gamma, "in [0, 1): the real episodes are never terminated, so every step bootstraps")
        if not 0 < self.tau <= 1:
            bad("tau", self.tau, "in (0, 1]")


@dataclasses.dataclass
class AnySolverConfig(OfflineSolverConfig, MPCSolverConfig, SACSolverConfig):
    """Every solver kind's fields: what a recipe's solver section composes into, before it is
    narrowed to its kind's config."""

    kind: str = "sac"


def solver_union() -> type:
    """The config a recipe's ``evaluation.solver`` section composes into: :class:`AnySolverConfig`,
    plus the fields of any registered solver kind that it lacks, as :func:`model_union`."""
    return registry.union_of(AnySolverConfig, registry.solver_kinds())


#: kind -> its solver config class (the registered solver kinds).
SOLVER_KINDS: Mapping[str, type] = _Registered(registry.solver_kinds, lambda kind: kind.config)


@dataclasses.dataclass
class EvaluationConfig(Checked):
    """Offline evaluation of saved buffers: evaluation model, task policies, real episodes.

    Example:
        >>> evaluation = EvaluationConfig(steps=[500, 1000], episodes=1)
        >>> evaluation.tasks, evaluation.solver.kind, evaluation.policy.episodes
        (['halfcheetah-running', 'halfcheetah-flipping'], 'sac', 247)
        >>> EvaluationConfig(episodes=0)
        Traceback (most recent call last):
            ...
        ValueError: episodes=0: expected a positive integer.
    """

    steps: List[int] = dataclasses.field(default_factory=lambda: list(range(2000, 20_001, 2000)))
    tasks: List[str] = dataclasses.field(default_factory=lambda: ["halfcheetah-running", "halfcheetah-flipping"])
    episodes: int = 3
    # "method": the exploration's own model class (the authors' code; a method without a model,
    # e.g. Random, uses ``ensemble``); "ensemble": ``ensemble`` for every method (the paper's text).
    model: str = "method"
    ensemble: ModelConfig = dataclasses.field(default_factory=lambda: model_union()(kind="ensemble"))
    epochs: int = 200  # the evaluation model's epochs, whichever model it is
    # At least this many minibatch updates (more epochs on a small buffer); null: `epochs` only,
    # the authors' fit. 60 epochs are 4680 updates on 20k transitions but 420 on 2000.
    min_updates: Optional[int] = None
    # The evaluation model's training noise: none in the authors' code (their Panda's 0.002 is
    # exploration's only).
    train_noise: TrainingNoise = dataclasses.field(default_factory=TrainingNoise)
    # The headline score per (task, step): "mean" over episodes, or the authors' Panda score
    # "sum_of_best" (each episode's score summed over the episodes); summary.csv holds both.
    score: str = "mean"
    # The authors keep HalfCheetah's exploration noise while evaluating; the Panda uses none.
    observation_noise: float = 0.02
    # Record every real evaluation episode as a clip (TorchRL's VideoRecorder, through the run's
    # logger; with logger=csv, <run_dir>/videos/<task>_step<k>_episode<i>.gif; logger=none: none).
    video: bool = False
    # With video: record the first this many episodes of each (step, task); null: every one.
    # Rendering costs about 0.1 s per real step on a CPU (EGL).
    video_episodes: Optional[int] = None
    # How each task is solved from the fitted model: "sac" (the agent of `policy` below, the
    # authors') or "mpc" (planning at every real step; `policy` is then unused, unless a
    # terminal value trains its agent); or without one, "offline" (IQL on the relabelled data).
    solver: SolverConfig = dataclasses.field(default_factory=lambda: solver_union()())
    policy: PolicyConfig = dataclasses.field(
        # 3 random + 247 policy episodes: the authors' 250 in all.
        default_factory=lambda: PolicyConfig(episodes=247, horizon=100, reset_replay=False, sac=SACConfig(alpha=0.4))
    )

    def check(self) -> None:
        if not all(step > 0 for step in self.steps):
            bad("steps", list(self.steps), "positive real steps")
        if len(set(self.tasks)) != len(self.tasks):
            # Empty is allowed (explore only); a task named twice would be scored twice.
            bad("tasks", list(self.tasks), "distinct task names (or [] to explore without scoring)")
        check_positive(self, "episodes")
        check_choice(self, "model", EVALUATION_MODELS)
        check_non_negative(self, "epochs")
        if self.min_updates is not None and self.min_updates < 1:
            bad("min_updates", self.min_updates, "a positive number of minibatch updates, or null for none")
        check_choice(self, "score", SCORES)
        check_non_negative(self, "observation_noise", what="a non-negative std")
        if self.video_episodes is not None and self.video_episodes < 1:
            bad("video_episodes", self.video_episodes, "a positive number of episodes, or null for every one")


@dataclasses.dataclass
class RunConfig(Checked):
    """One run: a method preset on an environment, exploration then evaluation.

    A recipe (:func:`~torchrl_bmbrl.configs.recipes.load_config`) composes into this schema;
    built in code, it checks the sections against each other (the steps, the tasks' env).

    Example:
        >>> run = RunConfig(method="mine", exploration=ExplorationConfig(steps=1000),
        ...                 evaluation=EvaluationConfig(steps=[1000]))
        >>> run.env, run.run_dir  # the run dir resolves when a recipe is composed
        ('torchrl_bmbrl/MagellanHalfCheetah-v5', 'runs/${method}/seed${seed}')
        >>> RunConfig(method="mine", evaluation=EvaluationConfig(steps=[40_000]))
        Traceback (most recent call last):
            ...
        ValueError: evaluation.steps=[40000]: expected steps in (0, exploration.steps=20000].
    """

    method: str = MISSING
    # The size preset composed over the recipe (``recipes/scale/<name>.yaml``): "paper" (the
    # recipe's own sizes) or "cpu" (the CPU study's); selected with the ``scale=cpu`` override.
    scale: str = "paper"
    # The env id: the authors' 19-D HalfCheetah (``env=halfcheetah``). ``env=halfcheetah_v5`` and
    # ``env=panda`` select ``recipes/env/<name>.yaml``, which set it with that env's tasks and
    # settings; ``env=<id>`` of a registered env sets only the id (its tasks must be that env's).
    env: str = "torchrl_bmbrl/MagellanHalfCheetah-v5"
    seed: int = 0
    device: str = "cpu"
    threads: Optional[int] = None  # torch CPU threads (None: torch's default)
    run_dir: str = "runs/${method}/seed${seed}"
    logger: str = "csv"
    progress: bool = True
    exploration: ExplorationConfig = dataclasses.field(default_factory=ExplorationConfig)
    evaluation: EvaluationConfig = dataclasses.field(default_factory=EvaluationConfig)
    # Methods `bmbrl run` runs beside this one at the same sizes: name -> the settings that
    # differ (e.g. ``{Random: {exploration: {mode: random}}}``), each in a sibling run dir.
    compare: Dict[str, Any] = dataclasses.field(default_factory=dict)
    extra: Any = None  # free-form notes carried into the saved config

    def check(self) -> None:
        from torchrl_bmbrl.envs.tasks import get_task, list_tasks

        ex, ev = self.exploration, self.evaluation
        check_choice(self, "logger", ("csv", "tensorboard", "wandb", "none"))
        if self.threads is not None and self.threads < 1:
            bad("threads", self.threads, "a positive number of CPU threads or null")
        check_device(self)
        for prefix, policy in (("exploration", ex.policy), ("evaluation", ev.policy)):
            if policy.cudagraphs and not self.device.startswith("cuda"):
                bad(f"{prefix}.policy.cudagraphs", policy.cudagraphs, f"false on device {self.device!r} (CUDA graphs need device=cuda)")
        if ev.solver.kind == "mpc":
            model_key = evaluation_model_key(self)
            check_plan_model(ev.solver, ex.model if model_key == "exploration.model" else ev.ensemble,
                             "evaluation.solver", model_key, hint="; or evaluation.model=ensemble")
        for task in ev.tasks:
            if task not in list_tasks():
                bad("evaluation.tasks", task, f"registered task names {list_tasks()}")
            own = [name for name in list_tasks() if get_task(name).env_id == self.env]
            if get_task(task).env_id == self.env:
                continue
            # A task scores episodes of its own env with a model of env's states: one inherited
            # from the recipe's env is refused here, before a step is explored.
            if own:
                from torchrl_bmbrl.configs.options import env_options

                option = env_options().get(self.env)
                hint = f" (env={option} selects them)" if option else ""
                bad("evaluation.tasks", task, f"tasks of env={self.env!r}, {own}{hint}; {task!r} runs in {get_task(task).env_id!r}")
            bad("evaluation.tasks", task, f"tasks of env={self.env!r}, which has none registered: evaluation.tasks=[] "
                f"explores without evaluating (register a Task with torchrl_bmbrl.envs.register_task to score one); "
                f"{task!r} runs in {get_task(task).env_id!r}")
        if any(not 0 < step <= ex.steps for step in ev.steps):
            bad("evaluation.steps", list(ev.steps), f"steps in (0, exploration.steps={ex.steps}]")


#: ``model/`` group: kind -> its node (the defaults, and the ``_target_`` that builds it).
MODEL_CONFIGS: Mapping[str, ModelConfig] = _Registered(registry.model_kinds, lambda kind: kind.config())
#: ``utility/`` group: name -> its node.
UTILITY_CONFIGS: Mapping[str, UtilityConfig] = _Registered(
    registry.utilities, lambda utility: UtilityConfig(_target_=utility.target, name=utility.name))


def evaluation_model_key(cfg) -> str:
    """The config section the evaluation model is built from: ``"exploration.model"`` (the
    method's own model, ``evaluation.model: method`` for a method that has one) or
    ``"evaluation.ensemble"``."""
    own = cfg.evaluation.model == "method" and cfg.exploration.mode in ("active", "reactive")
    return "exploration.model" if own else "evaluation.ensemble"


def _register_builtins() -> None:
    """Registers the built-in kinds as a user's are; their builders are the factories of
    :mod:`torchrl_bmbrl.configs.factories` and :mod:`torchrl_bmbrl.solvers.registry`, named by
    their dotted paths (the factories import this module; the solvers sit above it)."""
    from torchrl_bmbrl.models import DeepEnsemble, MCDropout, SubnetLaplace

    for kind, config, model in (("ensemble", EnsembleConfig, DeepEnsemble), ("dropout", DropoutConfig, MCDropout),
                                ("laplace", LaplaceConfig, SubnetLaplace)):
        registry.register_model_kind(kind, config, model=model)
    for name in ("entropy", "jrd", "mutual_information", "disagreement", "prediction_error"):
        registry.register_utility(name, f"{_BUILDERS}.{name}_utility")
    for kind, config in (("sac", SACSolverConfig), ("mpc", MPCSolverConfig), ("offline", OfflineSolverConfig)):
        registry.register_solver(kind, config, f"torchrl_bmbrl.solvers.registry.{kind}_solver")


_register_builtins()
ConfigStore.instance().store(name="run_config", node=RunConfig)
