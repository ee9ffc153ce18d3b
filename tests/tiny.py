"""Overrides that make a recipe's exploration (and evaluation) run in seconds (tests that run whole recipes)."""

EXPLORATION = [
    "exploration.steps=30", "exploration.warmup_steps=20", "exploration.replan_every=10", "exploration.save_every=10",
    "exploration.model.kind=ensemble", "exploration.model.num_samples=3", "exploration.model.hidden_sizes=[16]",
    "exploration.model.epochs=2", "exploration.model.batch_size=32", "exploration.policy.episodes=1",
    "exploration.policy.horizon=5", "exploration.policy.num_actors=8", "exploration.policy.warmup_episodes=1",
    "exploration.policy.reactive_updates=2", "exploration.policy.sac.hidden_sizes=[16]",
    "exploration.policy.sac.batch_size=32", "evaluation.steps=[30]", "logger=none",
]

# With EXPLORATION, a whole HalfCheetah run (explore, then evaluate) in a few seconds.
EVALUATION = [
    "evaluation.tasks=[halfcheetah-running]", "evaluation.episodes=1", "evaluation.epochs=2", "evaluation.min_updates=null",
    "evaluation.ensemble.num_samples=2", "evaluation.ensemble.hidden_sizes=[16]", "evaluation.policy.episodes=1",
    "evaluation.policy.horizon=5", "evaluation.policy.num_actors=8", "evaluation.policy.reactive_updates=2",
    "evaluation.policy.sac.hidden_sizes=[16]", "evaluation.policy.sac.batch_size=32",
]
