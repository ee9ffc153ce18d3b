"""The project's plain-PyTorch references: the floors that the library's speed and quality are measured against.

- :mod:`references.cem`: a CEM planner over any of the library's world models (task solvers, ``benchmarks/mpc.py``,
  ``studies/reference_seeds.py``);
- :mod:`references.sac`: one SAC v1 / v2 update with stacked twin Qs and fused Adam (``benchmarks/sac_update.py``);
- :mod:`references.step`: one imagined step at the quickstart's sizes (``benchmarks/step_overhead.py``).

The math is plain tensors: no TensorDict, no TorchRL. Each file runs alone and prints its own time
(``python benchmarks/references/cem.py``, ``sac.py``, ``step.py``). The benchmarks in ``benchmarks/`` run as scripts,
so ``from references import cem`` finds this folder; a study loads a file by its path.
"""
