"""A toy exploration utility in one file: the builder and one registration.

Its utility is the members' disagreement (the built-in module), built by a function that
counts the modules it builds, so a test can see the run used it.
"""

from __future__ import annotations

from torchrl_bmbrl.configs.registry import register_utility
from torchrl_bmbrl.utilities import Disagreement

built = []  # the modules this builder made


def toy_utility(model, *, squash: bool, **unused) -> Disagreement:
    built.append(Disagreement(squash=squash))
    return built[-1]


register_utility("toy_spread", toy_utility)
