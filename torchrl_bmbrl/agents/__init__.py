"""Agents: a learner's networks, loss, replay and optimiser in one object (the SAC agent the
exploration and task policies are)."""
