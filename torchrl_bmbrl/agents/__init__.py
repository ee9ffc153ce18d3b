"""Agents: a learner's networks, loss, replay and optimiser in one object (the SAC agent the
exploration and task policies are)."""

from torchrl_bmbrl._exports import lazy_exports

__getattr__, __dir__, __all__ = lazy_exports(
    __name__,
    {
        "sac": ["SACAgent", "SACConfig", "make_sac"],
    },
)
