"""Clips of real episodes that render only the frames they keep."""

from __future__ import annotations

from typing import Callable

import numpy as np
import torch
from torchrl.envs import EnvBase
from torchrl.record import VideoRecorder


class RenderingVideoRecorder(VideoRecorder):
    """TorchRL's :class:`~torchrl.record.VideoRecorder` that renders its frames itself, and only
    the ones it keeps.

    A ``from_pixels`` env renders at every step and a ``VideoRecorder(skip=k)`` then drops
    ``k - 1`` frames of ``k``. Without a GPU, MuJoCo renders through a software EGL at about
    50 ms a frame, so that half of a clip's cost was frames thrown away. This recorder counts
    the reset and the steps as ``VideoRecorder`` counts its calls and renders the same frames;
    the env's observations do not change (no ``"pixels"`` entry).

    Args:
        logger: as ``VideoRecorder``'s (the run's logger; ``None``: keep the frames only).
        tag: the clip's name.
        render: returns the current frame, an ``(H, W, 3)`` uint8 array (a gymnasium env's
            ``render`` in ``rgb_array`` mode).
        skip: keep every ``skip``-th frame, counting the reset as the first.
        **kwargs: passed to ``VideoRecorder`` (``fps``, ``max_frames``, ...).

    Example:
        >>> import os
        >>> from torchrl_bmbrl.envs import RenderingVideoRecorder, make_env
        >>> from torchrl_bmbrl.envs.recording import renderer
        >>> _ = os.environ.setdefault("MUJOCO_GL", "egl")  # headless
        >>> env = make_env("HalfCheetah-v5", seed=0, render_mode="rgb_array", width=64, height=64)
        >>> recorder = RenderingVideoRecorder(None, "clip", render=renderer(env), skip=2)
        >>> env = env.append_transform(recorder)
        >>> _ = env.rollout(4)
        >>> len(recorder.obs)  # the reset and 4 steps: frames 2 and 4
        2
    """

    def __init__(self, logger, tag: str, *, render: Callable[[], np.ndarray], skip: int = 2, **kwargs) -> None:
        if not isinstance(skip, int) or skip < 1:
            raise ValueError(f"skip={skip!r}: expected a positive integer.")
        super().__init__(logger, tag, in_keys=[], skip=1, **kwargs)
        self.render = render
        self.every = skip
        self.calls = 0

    def _call(self, next_tensordict):
        self.calls += 1
        if self.calls % self.every == 0:
            self._apply_transform(torch.as_tensor(np.ascontiguousarray(self.render())))
        return next_tensordict

    def dump(self, suffix: str | None = None, step: int | None = None) -> None:
        super().dump(suffix=suffix, step=step)
        self.calls = 0


def renderer(env: EnvBase) -> Callable[[], np.ndarray] | None:
    """The ``render`` of the gymnasium env under a TorchRL env made in ``rgb_array`` mode
    (``make_env(..., render_mode="rgb_array")``), or ``None`` if it does not render."""
    inner = getattr(getattr(env, "base_env", env), "_env", None)
    if inner is None or getattr(inner, "render_mode", None) != "rgb_array":
        return None
    return inner.render
