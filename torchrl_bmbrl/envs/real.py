"""Real environments: one factory for registered environments and gymnasium ids.

:func:`make_env` returns a TorchRL environment ready for the pipeline: float32 observations
(gymnasium's MuJoCo tasks emit float64), a ``step_count`` entry with optional truncation
after ``max_episode_steps``, and optional Gaussian observation noise
(:class:`~torchrl_bmbrl.envs.noise.ObservationNoise`). Users add their own environments with
:func:`register_env`; everything else is looked up in gymnasium's registry.

Example:
    >>> from torchrl_bmbrl.envs.real import make_env
    >>> env = make_env("Pendulum-v1", seed=0, max_episode_steps=10)
    >>> env.rollout(20)["next", "observation"].shape
    torch.Size([10, 3])
"""

from __future__ import annotations

import difflib
import importlib
import logging
from typing import Any, Callable

import numpy as np
import torch
from tensordict import TensorDictBase
from torchrl.data import TensorSpec
from torchrl.envs import DoubleToFloat, EnvBase, GymEnv, GymWrapper, StepCounter, Transform, TransformedEnv

from torchrl_bmbrl.envs.noise import ObservationNoise

__all__ = ["FiniteActionGuard", "action_bounds", "list_envs", "make_env", "register_env"]

logger = logging.getLogger(__name__)

EnvFactory = Callable[..., Any]

_FACTORIES: dict[str, EnvFactory] = {}

#: The built-in env modules, each with the gymnasium namespace whose ids it registers on import
#: (``None``: it registers tasks on gymnasium's own ids). Importing one registers its tasks and
#: exploration probes too (:func:`~torchrl_bmbrl.envs.tasks.load_builtin_envs`).
BUILTIN_ENV_MODULES: dict[str, str | None] = {
    "torchrl_bmbrl.envs.halfcheetah": "torchrl_bmbrl/MagellanHalfCheetah",
    "torchrl_bmbrl.envs.halfcheetah_v5": None,
    "torchrl_bmbrl.envs.panda": "torchrl_bmbrl/Panda",
}


def register_env(name: str, factory: EnvFactory, *, overwrite: bool = False) -> EnvFactory:
    """Registers ``factory`` under ``name`` for :func:`make_env`.

    Args:
        name: the id users pass to :func:`make_env`. Registered names take precedence over
            gymnasium ids.
        factory: ``factory(**kwargs)`` returning a TorchRL :class:`~torchrl.envs.EnvBase` or a
            ``gymnasium.Env`` (wrapped with TorchRL's ``GymWrapper``). It receives the extra
            keyword arguments of :func:`make_env`; :func:`make_env` handles device, seed,
            dtype, step counting and noise itself.
        overwrite: replace an existing registration instead of failing.

    Returns:
        ``factory``, so that this can be used as a decorator through ``functools.partial``.

    Raises:
        ValueError: if ``name`` is already registered and ``overwrite`` is False, or if
            ``factory`` is not callable.

    Example:
        >>> from torchrl.envs import GymEnv
        >>> _ = register_env("my-pendulum", lambda **kw: GymEnv("Pendulum-v1", **kw))
        >>> make_env("my-pendulum").action_spec.shape
        torch.Size([1])
    """
    if not callable(factory):
        raise ValueError(f"register_env({name!r}): factory={factory!r} is not callable.")
    if name in _FACTORIES and not overwrite:
        raise ValueError(f"An environment named {name!r} is already registered.")
    _FACTORIES[name] = factory
    return factory


def list_envs() -> list[str]:
    """Names registered with :func:`register_env` (gymnasium ids are not listed).

    Example:
        >>> from torchrl.envs import GymEnv
        >>> _ = register_env("toy-pendulum", lambda **kw: GymEnv("Pendulum-v1", **kw))
        >>> "toy-pendulum" in list_envs(), "Pendulum-v1" in list_envs()
        (True, False)
    """
    return sorted(_FACTORIES)


def make_env(
    env_id: str,
    *,
    device: torch.device | str = "cpu",
    seed: int | None = None,
    observation_noise_std: float = 0.0,
    max_episode_steps: int | None = None,
    **kwargs,
) -> EnvBase:
    """Builds the real environment ``env_id`` as a TorchRL env.

    Args:
        env_id: a name registered with :func:`register_env`, or a gymnasium id (ids starting
            with ``torchrl_bmbrl/`` are registered by :mod:`torchrl_bmbrl.envs.halfcheetah` and
            :mod:`torchrl_bmbrl.envs.panda`, which are imported on demand).
        device: device of the env's tensors.
        seed: seeds the simulator's resets and the observation noise: the same actions then
            give the same episode. Random actions (``env.rollout(n)`` without a policy,
            ``env.rand_step``) are drawn by the action spec from torch's default generator,
            which this does not touch: ``torch.manual_seed(seed)`` seeds them too.
        observation_noise_std: std of the Gaussian noise added to every observation the agent
            sees (0: none; MAX and the authors use 0.02 on HalfCheetah while exploring).
        max_episode_steps: episodes are truncated after this many steps (``("next",
            "truncated")``); None keeps the environment's own limit.
        **kwargs: passed to the registered factory or to ``gymnasium.make``.

    Returns:
        A :class:`~torchrl.envs.TransformedEnv` with float32 observations, a ``step_count``
        entry and a :class:`FiniteActionGuard` (a NaN or infinite action raises before it
        reaches the simulator or robot).

    Raises:
        ValueError: for an unknown ``env_id`` (the message lists the known ones), a negative
            ``observation_noise_std`` or a ``max_episode_steps`` below 1.

    Example:
        >>> env = make_env("HalfCheetah-v5", seed=0, max_episode_steps=100,
        ...                observation_noise_std=0.02)
        >>> env.reset()["observation"].dtype
        torch.float32
    """
    if not observation_noise_std >= 0:
        raise ValueError(
            f"make_env({env_id!r}): observation_noise_std={observation_noise_std}, expected >= 0."
        )
    if max_episode_steps is not None and (
        not isinstance(max_episode_steps, int) or max_episode_steps < 1
    ):
        raise ValueError(
            f"make_env({env_id!r}): max_episode_steps={max_episode_steps!r}, expected an "
            "integer >= 1 or None."
        )
    device = torch.device(device)
    route_mujoco_warnings()
    base = _make_base_env(env_id, device=device, max_episode_steps=max_episode_steps, **kwargs)

    env = TransformedEnv(base)
    double_keys = [
        key
        for key, spec in base.observation_spec.items(include_nested=True, leaves_only=True)
        if spec.dtype == torch.float64
    ]
    if double_keys:
        env.append_transform(DoubleToFloat(in_keys=double_keys))
    if observation_noise_std > 0:
        observation_keys = [
            key
            for key, spec in env.observation_spec.items(include_nested=True, leaves_only=True)
            if spec.dtype.is_floating_point
        ]
        env.append_transform(
            ObservationNoise(
                observation_noise_std, in_keys=observation_keys, seed=_derived_seed(seed)
            )
        )
    env.append_transform(StepCounter(max_steps=max_episode_steps))
    # Last, so that its inverse sees the action first, before any other transform or the env.
    env.append_transform(FiniteActionGuard(env_id))
    if seed is not None:
        env.set_seed(seed)
    logger.debug("make_env(%r): %s", env_id, env.transform)
    return env


class FiniteActionGuard(Transform):
    """Refuses a non-finite action before the env steps: the step raises ``ValueError`` naming
    the step and the action. MuJoCo accepts a NaN command with only a warning, and one robot
    step with a NaN command is one too many.

    Args:
        name: what the message calls the env.

    Example:
        >>> env = make_env("Pendulum-v1", seed=0)
        >>> td = env.reset().set("action", torch.tensor([float("nan")]))
        >>> env.step(td)
        Traceback (most recent call last):
        ...
        ValueError: Pendulum-v1: non-finite action at step 0: [nan]; the env was not stepped.
    """

    def __init__(self, name: str = "env", *, action_key="action"):
        super().__init__(in_keys=[], out_keys=[], in_keys_inv=[action_key])
        self.name, self.action_key = name, action_key

    def _inv_call(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get(self.action_key, None)
        if action is not None and not torch.isfinite(action).all():
            step = tensordict.get("step_count", None)
            where = "" if step is None else f" at step {step.reshape(-1).tolist()[0] if step.numel() == 1 else step.reshape(-1).tolist()}"
            raise ValueError(f"{self.name}: non-finite action{where}: {action.tolist()}; the env was not stepped.")
        return tensordict


#: MuJoCo warnings about the env's own model file, not ours to fix: logged at debug level.
#: gymnasium's HalfCheetah XML still sets ``settotalmass``, which MuJoCo 3.3+ deprecates.
_KNOWN_MUJOCO_WARNINGS = ("compiler attribute 'settotalmass' is deprecated",)


def import_builtin_env(module: str) -> None:
    """Imports the built-in env ``module`` (of :data:`BUILTIN_ENV_MODULES`), which registers its
    envs, tasks and probes; skipped when its simulator is not installed."""
    try:
        importlib.import_module(module)
    except ModuleNotFoundError as err:
        if err.name != module:
            raise


def action_bounds(action_spec: TensorSpec) -> tuple[torch.Tensor, torch.Tensor]:
    """``(low, high)`` of one action, ``[A]`` each, from a (possibly batched) bounded spec.

    A batched env's spec repeats the same bounds for every sub-env: the first are returned.

    Example:
        >>> from torchrl.data import Bounded
        >>> action_bounds(Bounded(-torch.ones(4, 2), 2 * torch.ones(4, 2), shape=(4, 2)))  # 4 envs' spec
        (tensor([-1., -1.]), tensor([2., 2.]))
    """
    dim = action_spec.shape[-1]
    return action_spec.space.low.reshape(-1, dim)[0], action_spec.space.high.reshape(-1, dim)[0]


def route_mujoco_warnings() -> None:
    """Sends MuJoCo's warnings to :mod:`logging` instead of printing them, unless the process
    already installed its own handler (``mujoco.set_mju_user_warning``).

    MuJoCo prints a warning from C every time gymnasium compiles an XML that uses a deprecated
    attribute (six times per quickstart); known ones about the envs' own model files go to
    ``logger.debug``, any other to ``logger.warning``. A no-op without MuJoCo.

    Example:
        >>> route_mujoco_warnings()  # idempotent
    """
    try:
        import mujoco
    except ImportError:
        return
    if mujoco.get_mju_user_warning() is not None:
        return

    def handler(message: str) -> None:
        known = any(message.startswith(text) for text in _KNOWN_MUJOCO_WARNINGS)
        logger.log(logging.DEBUG if known else logging.WARNING, "MuJoCo: %s", message)

    mujoco.set_mju_user_warning(handler)


def _derived_seed(seed: int | None) -> int | None:
    # A torch generator seeded with `seed` itself would replay the global torch stream of a
    # user who also called torch.manual_seed(seed): the noise would equal the policy's samples.
    if seed is None:
        return None
    return int(np.random.SeedSequence([seed, 0x0B5]).generate_state(1)[0])


def _make_base_env(
    env_id: str, *, device: torch.device, max_episode_steps: int | None, **kwargs
) -> EnvBase:
    if env_id in _FACTORIES:
        env = _FACTORIES[env_id](**kwargs)
        if isinstance(env, EnvBase):
            return env.to(device)
        return GymWrapper(env, device=device)

    import gymnasium

    for module, prefix in BUILTIN_ENV_MODULES.items():
        if prefix is not None and env_id.startswith(prefix):
            import_builtin_env(module)
    if env_id not in gymnasium.registry:
        raise ValueError(_unknown_env_message(env_id, sorted(gymnasium.registry)))
    if max_episode_steps is not None:
        # Gymnasium's own TimeLimit would otherwise cut longer episodes (HalfCheetah: 1000).
        kwargs["max_episode_steps"] = max_episode_steps
    return GymEnv(env_id, device=device, **kwargs)


def _unknown_env_message(env_id: str, gym_ids: list[str]) -> str:
    registered = list_envs()
    close = difflib.get_close_matches(env_id, registered + gym_ids, n=3)
    hint = f" Did you mean {close}?" if close else ""
    return (
        f"Unknown environment {env_id!r}.{hint} Registered with register_env: {registered}; "
        f"gymnasium ids: {gym_ids}."
    )
