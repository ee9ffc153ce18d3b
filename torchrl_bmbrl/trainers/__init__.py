"""Trainers: TorchRL ``Trainer`` subclasses, their hooks and the SAC optimisation stepper."""
