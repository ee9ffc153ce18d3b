"""Explicit random streams: one :class:`torch.Generator` per purpose, made from the run's seed.

A run draws from named streams (:data:`STREAMS`): the real env's resets and noise, its warm-up actions, the world
model's initial weights, its fits (minibatch order, training noise, re-initialisation), its
posterior and dropout samples, the imagined env, SAC's own draws, and the draws of a refit's
health figures (:mod:`torchrl_bmbrl.metrics.health`). Each stream at a real
step is its own generator, derived from ``(seed, stream, step)`` alone
(:func:`stream_generator`), so nothing one method draws (a model's initial weights) shifts what
another draws (the random warm-up actions), and a run resumed at step ``k`` draws what the
uninterrupted run drew from step ``k``.

TorchRL's distributions and samplers (a ``TanhNormal``'s ``rsample``, an env's
``rand_action``) take no generator: they draw from torch's default generator.
:func:`as_default_generator` lends that generator a stream's state for a block and gives the caller's
state back after it, so those draws come from the explicit stream too and the caller's global
stream is left as it was.

Example:
    >>> a, b = stream_generator(0, "warmup", step=3), stream_generator(0, "warmup", step=3)
    >>> bool(torch.equal(torch.rand(4, generator=a), torch.rand(4, generator=b)))
    True
    >>> before = torch.random.get_rng_state()
    >>> with as_default_generator(stream_generator(0, "sac")):
    ...     inside = torch.rand(3)
    >>> bool(torch.equal(torch.random.get_rng_state(), before))
    True
    >>> with as_default_generator(stream_generator(0, "sac")):
    ...     bool(torch.equal(torch.rand(3), inside))
    True
"""

from __future__ import annotations

import contextlib
import warnings
import zlib
from typing import Iterator

import numpy as np
import torch

#: The named streams of a run.
STREAMS = ("warmup", "model_init", "model_fit", "posterior", "imagination", "sac", "act", "evaluation", "evaluation_env",
           "evaluation_fit", "real_env", "health")


def stream_seed(seed: int, stream: str, step: int = 0, index: int = 0) -> int:
    """A 63-bit seed for ``stream`` at ``step`` of the run seeded ``seed`` (``index``: which of
    several draws of that step, e.g. an evaluation episode).

    Raises:
        ValueError: for a stream name not in :data:`STREAMS`, or a negative seed or step.
    """
    if stream not in STREAMS:
        raise ValueError(f"stream={stream!r}: expected one of {STREAMS}.")
    if min(int(seed), int(step), int(index)) < 0:
        raise ValueError(f"seed={seed!r}, step={step!r}, index={index!r}: expected non-negative integers.")
    words = [int(seed), zlib.crc32(stream.encode()), int(step), int(index)]
    return int(np.random.SeedSequence(words).generate_state(1, np.uint64)[0] >> 1)


def stream_generator(
    seed: int, stream: str, *, step: int = 0, index: int = 0, device: str | torch.device = "cpu"
) -> torch.Generator:
    """A fresh generator on ``device`` for ``stream`` at ``step`` (see :func:`stream_seed`)."""
    return generator_of(stream_seed(seed, stream, step, index), device=device)


def generator_of(stream_seed_value: int, *, device: str | torch.device = "cpu") -> torch.Generator:
    """A fresh generator on ``device`` for a seed that :func:`stream_seed` (or
    :func:`evaluation_seeds`) derived: how a component handed one such seed draws from it."""
    generator = torch.Generator(device=torch.device(device))
    generator.manual_seed(int(stream_seed_value))
    return generator


@contextlib.contextmanager
def as_default_generator(generator: torch.Generator) -> Iterator[torch.Generator]:
    """Torch's default generator of ``generator``'s device draws from ``generator`` in the block.

    On exit the stream's advanced state is written back to ``generator`` and the default
    generator gets the caller's state back. (A model's
    :meth:`~torchrl_bmbrl.models.BayesianWorldModel.drawing_from` is another thing: the pool of
    posterior draws its forwards take.)

    Example:
        >>> g = generator_of(0)
        >>> with as_default_generator(g):
        ...     first = torch.rand(2)
        >>> bool(torch.equal(first, torch.rand(2, generator=generator_of(0))))  # g's draws, g advanced
        True
    """
    device = generator.device
    if device.type == "cuda":
        index = device.index if device.index is not None else torch.cuda.current_device()
        default = torch.cuda.default_generators[index]
        devices = [index]
    else:
        default, devices = torch.default_generator, []
    with torch.random.fork_rng(devices=devices):
        default.set_state(generator.get_state())
        try:
            yield generator
        finally:
            generator.set_state(default.get_state())


def drawing_from(generator: torch.Generator):
    """Deprecated name of :func:`as_default_generator` (``drawing_from`` is a model's pool of
    posterior draws, :meth:`~torchrl_bmbrl.models.BayesianWorldModel.drawing_from`).

    Example:
        >>> import warnings
        >>> with warnings.catch_warnings(record=True) as caught:
        ...     warnings.simplefilter("always")
        ...     with drawing_from(generator_of(0)):
        ...         pass
        >>> caught[0].category.__name__
        'FutureWarning'
    """
    warnings.warn("torchrl_bmbrl.seeding.drawing_from is renamed as_default_generator; the old name will be removed.",
                  FutureWarning, stacklevel=2)
    return as_default_generator(generator)


def episode_index(task: str, episode: int) -> int:
    """The ``index`` of an evaluation episode's streams: one integer per ``(task, episode)``."""
    return zlib.crc32(f"{task}/{int(episode)}".encode())


def evaluation_seeds(seed: int, step: int, task: str, episode: int) -> dict[str, int]:
    """The seeds of one evaluation episode, keyed by ``(seed, step, task, episode)``:
    ``"env"`` (the real env's reset and observation noise) and ``"solver"`` (every draw of the
    task solver: SAC's, the imagined env's, the planner's).

    Example:
        >>> a, b = evaluation_seeds(0, 1000, "halfcheetah-running", 1), evaluation_seeds(1, 1000, "halfcheetah-running", 0)
        >>> a["solver"] != b["solver"] and a["env"] != b["env"]
        True
    """
    index = episode_index(task, episode)
    return {"env": stream_seed(seed, "evaluation_env", step, index), "solver": stream_seed(seed, "evaluation", step, index)}
