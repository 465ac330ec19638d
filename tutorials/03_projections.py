# ---
# jupyter:
#   jupytext:
#     formats: ipynb,py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
#       format_version: '1.3'
#       jupytext_version: 1.19.8
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # 3. Trust-region projection layers
#
# TCE bounds every policy update with a **differentiable trust-region projection**
# (Otto et al., 2021): the network's Gaussian `N(mu, Sigma)` is mapped onto the closest
# Gaussian inside a trust region around the old policy, with separate bounds on the mean part
# and the covariance part of a distance. The projected policy is what the objective scores, so
# the update can never leave the region, however large the gradient step.
#
# `torchrl_tce.projections` has three layers (`"kl"`, `"frobenius"`, `"w2"`) and `"none"` for
# ablations. They are batched (one solve for thousands of rows), run in pure PyTorch and are
# differentiable (the KL layer's backward uses the implicit function theorem).

# %%
import math

import matplotlib.pyplot as plt
import torch

from torchrl_tce.projections import (
    EntropySchedule,
    gaussian_entropy,
    kl_cov,
    kl_mean,
    make_projection,
)

plt.rcParams["figure.dpi"] = 64  # small figures keep the committed notebooks small

torch.manual_seed(0)
dtype = torch.float64
old_loc = torch.zeros(2, dtype=dtype)
old_L = torch.eye(2, dtype=dtype)
# a new policy that moved far: shifted mean, stretched and rotated covariance
angle = torch.tensor(0.6, dtype=dtype)
rot = torch.stack([torch.stack([angle.cos(), -angle.sin()]), torch.stack([angle.sin(), angle.cos()])])
new_loc = torch.tensor([1.5, 0.8], dtype=dtype)
new_std = torch.tensor([2.5, 0.3], dtype=dtype)
new_L = torch.linalg.cholesky(rot @ torch.diag(new_std**2) @ rot.T)
print("KL mean part before:", float(kl_mean(new_loc, old_loc, old_L)),
      " covariance part:", float(kl_cov(new_L, old_L)))

# %% [markdown]
# ## One projection, three metrics
#
# The ellipses are the 2-std contours. Each layer moves the new policy back onto its own trust
# region boundary (`eps_mean = 0.1`, `eps_cov = 0.05` in its metric); the KL layer's projected
# policy has KL parts exactly at the bounds.

# %%
def ellipse(loc, L, **style):
    t = torch.linspace(0, 2 * math.pi, 200, dtype=dtype)
    points = loc[:, None] + 2 * L @ torch.stack([t.cos(), t.sin()])
    plt.plot(points[0].numpy(), points[1].numpy(), **style)


fig, axes = plt.subplots(1, 3, figsize=(12, 4), sharex=True, sharey=True)
for ax, name in zip(axes, ("kl", "frobenius", "w2")):
    proj = make_projection(name, eps_mean=0.1, eps_cov=0.05)
    res = proj(new_loc, new_L, old_loc, old_L)
    d_mean, d_cov = proj.distance(res.loc, res.scale_tril, old_loc, old_L)
    assert float(d_mean) <= 0.1 * (1 + 1e-6) and float(d_cov) <= 0.05 * (1 + 1e-6)
    plt.sca(ax)
    ellipse(old_loc, old_L, color="k", label="old policy")
    ellipse(new_loc, new_L, color="tab:red", ls="--", label="network output")
    ellipse(res.loc, res.scale_tril, color="tab:blue", lw=2, label="projected")
    ax.set(title=f"{name}: d_mean {float(d_mean):.3f}, d_cov {float(d_cov):.3f}", aspect="equal")
axes[0].legend(fontsize=8, loc="lower left")
fig.tight_layout()
plt.show()

kl = make_projection("kl", eps_mean=0.1, eps_cov=0.05)(new_loc, new_L, old_loc, old_L)
print("KL projection: mean part", float(kl_mean(kl.loc, old_loc, old_L)), "covariance part",
      float(kl_cov(kl.scale_tril, old_L)))

# %% [markdown]
# ## Batched and differentiable
#
# A batch of contextual Gaussians (one per episode) is projected in one call; a policy with one
# shared covariance (TCE's default) passes a `[n, n]` factor, projected once. Gradients flow
# through the projection: the gradient of a loss on the projected mean matches a finite
# difference.

# %%
n, rows = 10, 256
proj = make_projection("kl", eps_mean=0.05, eps_cov=5e-3)
old_loc = torch.randn(rows, n, dtype=dtype)
A = torch.randn(rows, n, n, dtype=dtype) / n**0.5
old_L = torch.linalg.cholesky(A @ A.mT + 0.5 * torch.eye(n, dtype=dtype))
loc = (old_loc + 0.3 * torch.randn(rows, n, dtype=dtype)).requires_grad_(True)
L = (old_L * 1.3).requires_grad_(True)
res = proj(loc, L, old_loc, old_L)
print({k: round(float(v), 4) for k, v in res.diagnostics.items() if k.startswith(("frac", "kl"))})
assert float(kl_cov(res.scale_tril.detach(), old_L).max()) <= 5e-3 * (1 + 1e-6)

objective = lambda m: (m.sum(-1) ** 2).mean()  # noqa: E731
objective(res.loc).backward()
direction = torch.randn(rows, n, dtype=dtype)
h = 1e-6
with torch.no_grad():
    up = objective(proj(loc + h * direction, L, old_loc, old_L).loc)
    down = objective(proj(loc - h * direction, L, old_loc, old_L).loc)
finite_difference = float((up - down) / (2 * h))
analytic = float((loc.grad * direction).sum())
print(f"directional derivative: autograd {analytic:.6f}, finite difference {finite_difference:.6f}")
assert abs(analytic - finite_difference) < 1e-5 * max(1.0, abs(analytic))

shared = proj(loc.detach(), old_L[0] * 1.3, old_loc, old_L[0])
print("shared covariance: projected factor", tuple(shared.scale_tril.shape))

# %% [markdown]
# ## Entropy control
#
# An optional lower bound on the entropy of the projected policy, scheduled over training
# steps, keeps exploration from collapsing. `TCELoss` passes its `iteration` counter as the
# step; the trainer sets it from `projection.entropy_schedule` in the config.

# %%
schedule = EntropySchedule("linear", initial=5.0, target=-5.0, total_steps=10)
proj = make_projection("kl", eps_mean=0.05, eps_cov=5e-3, entropy_schedule=schedule)
small = torch.eye(n, dtype=dtype) * 0.1
bounds, entropies = [], []
for step in range(12):
    out = proj(torch.zeros(n, dtype=dtype), small, torch.zeros(n, dtype=dtype), small, step=step)
    bounds.append(schedule(step))
    entropies.append(float(gaussian_entropy(out.scale_tril)))
print("entropy of the unprojected policy:", round(float(gaussian_entropy(small)), 3))
plt.figure(figsize=(6, 3))
plt.plot(bounds, "k--", label="bound")
plt.plot(entropies, "o-", label="projected policy")
plt.xlabel("training step")
plt.ylabel("entropy [nats]")
plt.legend()
plt.show()
assert all(e >= b - 1e-9 for e, b in zip(entropies, bounds))
