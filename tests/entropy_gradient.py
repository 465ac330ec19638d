"""The check that an episodic loss's ``loss_entropy`` carries the entropy's gradient."""

from __future__ import annotations

import torch
from torch.distributions import MultivariateNormal


def assert_entropy_gradient(loss, net, td) -> None:
    """``loss(td)["loss_entropy"]`` has the gradient of ``-c_H`` times the mean entropy of the
    actor's own Gaussians (torch.distributions); ``td``: episodes of the current (= old) policy,
    so the projection is the identity."""
    out = loss(td)
    assert out["loss_entropy"].requires_grad
    grads = torch.autograd.grad(out["loss_entropy"], list(net.parameters()), allow_unused=True)
    params = loss.actor_network.get_dist_params(td.select(*loss.actor_network.in_keys).clone())
    entropy = MultivariateNormal(params["loc"], scale_tril=params["scale_tril"]).entropy().mean()
    expected = torch.autograd.grad(-loss.entropy_coef * entropy, list(net.parameters()), allow_unused=True)
    assert any(g is not None and g.abs().sum() > 0 for g in grads)
    for got, want in zip(grads, expected):
        if want is None:
            assert got is None or not got.abs().any()
        else:
            torch.testing.assert_close(got, want, rtol=1e-4, atol=1e-7)
