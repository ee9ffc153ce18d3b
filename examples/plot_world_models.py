"""
Three world models over a 1-D gap
=================================

Each Bayesian world model of the library fitted on the same toy data: a 1-D state ``s``, a
constant action, and a state change ``Δs = sin(s)`` observed with a little noise on
``s ∈ [-4, -1.5] ∪ [1.5, 4]``, so that nothing is seen in the gap ``(-1.5, 1.5)``. Per model the plot
shows the predictive mean of ``Δs`` and ± two standard deviations of its *epistemic* part
(the spread of the members' or samples' means, what the exploration utilities reward) and of
the total (epistemic plus the predicted noise).

A good model for active exploration knows what it does not know: its epistemic band should
be narrow on the data and widen inside the gap and beyond the data (at these toy sizes the
ensemble's and the Laplace posterior's do; MC dropout's band depends mostly on its dropout
rate). :doc:`/models` explains when to use which.
"""

# %%
# Toy data with a gap
# -------------------
import matplotlib.pyplot as plt
import torch
from tensordict import TensorDict

from torchrl_bmbrl.models import DeepEnsemble, MCDropout, SubnetLaplace

torch.manual_seed(0)
torch.set_num_threads(2)
n = 192
s = torch.cat([torch.empty(n // 2).uniform_(-4, -1.5), torch.empty(n // 2).uniform_(1.5, 4)]).unsqueeze(-1)
delta = torch.sin(s) + 0.05 * torch.randn_like(s)
data = TensorDict(
    {"observation": s, "action": torch.zeros(n, 1), ("next", "observation"): s + delta},
    batch_size=[n],
)

# %%
# The models, at toy sizes
# ------------------------
# The same width for all three; the Laplace posterior is over its 100 largest mean-path
# weights, with a fixed prior precision (``prior_precision="marglik"``, the default, fits it).
hidden = (64, 64)
models = {
    "DeepEnsemble (MAX)": DeepEnsemble(1, 1, num_members=5, hidden_sizes=hidden),
    "MCDropout": MCDropout(1, 1, num_samples=32, hidden_sizes=hidden),
    "SubnetLaplace": SubnetLaplace(1, 1, num_samples=32, hidden_sizes=hidden, subnet_size=100, prior_precision=5.0),
}
for name, model in models.items():
    losses = model.fit(data, epochs=120, batch_size=192, lr=5e-3, seed=0)
    print(f"{name:20s} final training loss {losses[-1]:7.3f}")

# %%
# Predictive mean and uncertainty on a grid
# -----------------------------------------
grid = torch.linspace(-6, 6, 200).unsqueeze(-1)
fig, axes = plt.subplots(1, 3, figsize=(12, 3.4), sharey=True)
for ax, (name, model) in zip(axes, models.items()):
    with torch.no_grad():
        moments = model.predict_moments(grid, torch.zeros(200, 1))
    mean = moments.loc[:, 0]
    epistemic = moments.epistemic_cov[:, 0, 0].sqrt()
    total = moments.cov[:, 0, 0].sqrt()
    x = grid[:, 0]
    ax.fill_between(x, mean - 2 * total, mean + 2 * total, alpha=0.2, label="± 2 std (total)")
    ax.fill_between(x, mean - 2 * epistemic, mean + 2 * epistemic, alpha=0.4, label="± 2 std (epistemic)")
    ax.plot(x, mean, label="mean")
    ax.plot(x, torch.sin(x), "k--", lw=0.8, label="true Δs")
    ax.scatter(s[::4, 0], delta[::4, 0], s=4, c="k", alpha=0.5)
    ax.axvspan(-1.5, 1.5, color="grey", alpha=0.1)
    ax.set_title(name)
    ax.set_xlabel("state s")
    ax.set_ylim(-3, 3)
    gap = (x.abs() < 0.7)
    on_data = epistemic[(x.abs() > 2) & (x.abs() < 3.5)].mean()
    print(f"{name:20s} mean epistemic std: on the data {on_data:.3f}, in the gap {epistemic[gap].mean():.3f}")
axes[0].set_ylabel("Δs")
axes[0].legend(fontsize=7, loc="lower left")
fig.tight_layout()
plt.show()
