"""
Exploration utilities over a 1-D gap
====================================

Every exploration utility of the library, scored by one deep ensemble fitted on toy data with
a gap: a 1-D state ``s``, a constant action and ``Δs = sin(s)`` observed on
``s ∈ [-4, -1.5] ∪ [1.5, 4]``. Each panel is one utility, evaluated on a grid of states: the
Jensen–Rényi divergence (MAX), the entropy of the moment-matched Gaussian (the paper's
utility), the members' disagreement, and the prediction error (PERX, which needs the true next
state and so is large wherever the *mean* is wrong, not where the model is unsure). The
formulas are on :doc:`/utilities`.
"""

# %%
# A deep ensemble fitted around a gap
# -----------------------------------
import matplotlib.pyplot as plt
import torch
from tensordict import TensorDict

from torchrl_bmbrl.models import DeepEnsemble
from torchrl_bmbrl.utilities import make_utility

torch.manual_seed(0)
torch.set_num_threads(2)
n = 192
s = torch.cat([torch.empty(n // 2).uniform_(-4, -1.5), torch.empty(n // 2).uniform_(1.5, 4)]).unsqueeze(-1)
data = TensorDict(
    {"observation": s, "action": torch.zeros(n, 1),
     ("next", "observation"): s + torch.sin(s) + 0.05 * torch.randn_like(s)},
    batch_size=[n],
)
model = DeepEnsemble(1, 1, num_members=5, hidden_sizes=(64, 64))
model.fit(data, epochs=120, batch_size=192, lr=5e-3, seed=0)

# %%
# The utilities on a grid of states
# ---------------------------------
# The model writes its predictions into a TensorDict (``("prediction", ...)`` entries), and
# every utility module reads them and writes ``"utility"``. The true next state is in the
# TensorDict too, so that the prediction error can be scored.
grid = torch.linspace(-6, 6, 200).unsqueeze(-1)
td = TensorDict(
    {"observation": grid, "action": torch.zeros(200, 1), ("next", "observation"): grid + torch.sin(grid)},
    batch_size=[200],
)
with torch.no_grad():
    model(td)
names = {"jrd": "Jensen–Rényi divergence", "entropy": "Gaussian entropy",
         "disagreement": "disagreement", "prediction_error": "prediction error"}
fig, axes = plt.subplots(1, 4, figsize=(13, 3))
for ax, (name, title) in zip(axes, names.items()):
    with torch.no_grad():
        u = make_utility(name, squash=False)(td.clone())["utility"].squeeze(-1)  # the raw utility
    ax.plot(grid[:, 0], u)
    ax.axvspan(-1.5, 1.5, color="grey", alpha=0.15, label="no data")
    ax.set_title(title)
    ax.set_xlabel("state s")
    inside, outside = u[grid[:, 0].abs() < 0.7].mean(), u[(grid[:, 0].abs() > 2) & (grid[:, 0].abs() < 3.5)].mean()
    print(f"{title:25s} mean in the gap {inside:8.3f}, on the data {outside:8.3f}")
axes[0].set_ylabel("utility")
axes[0].legend(fontsize=7)
fig.tight_layout()
plt.show()
