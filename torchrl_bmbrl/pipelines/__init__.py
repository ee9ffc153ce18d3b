"""Pipelines: the commands a run is made of (:mod:`.commands`), and the procedures they assemble
from trainers, agents and models: training agents in a model (:mod:`.training`), evaluating a buffer
(:mod:`.evaluation`), the model-free baseline (:mod:`.model_free`)."""
