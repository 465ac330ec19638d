"""ProDMP maths: boundary conditions, the ODE, derivatives, linearity, marginals, errors."""

from __future__ import annotations

import logging

import pytest
import torch
from tensordict import TensorDict

from tests.prodmp_reference import make_reference
from torchrl_tce.modules import ProDMP, ProDMPModule
from torchrl_tce.modules.prodmp import PRODMP_PRESETS, ProDMPBasis, cumulative_trapezoid

F64 = torch.float64

BOX_PUSHING = dict(PRODMP_PRESETS["box_pushing"])
METAWORLD = dict(PRODMP_PRESETS["metaworld"])
DELAYED = dict(num_dof=3, num_basis=3, tau=0.8, delay=0.3, alpha_phase=3.0, alpha=25.0,
               basis_bandwidth_factor=3.0, weights_scale=0.7, goal_scale=0.1,
               relative_goal=True, dt=0.008)
TWO_BASIS = dict(num_dof=2, num_basis=2, tau=1.0, alpha=25.0, dt=0.01)
ONE_BASIS = dict(num_dof=2, num_basis=1, tau=1.0, alpha=25.0, dt=0.01)
OUTSIDE = dict(num_dof=2, num_basis=6, num_basis_outside=1, tau=1.0, alpha=15.0, dt=0.01,
               weights_scale=2.0, goal_scale=0.5)
NO_GOAL = dict(num_dof=2, num_basis=5, tau=1.0, alpha=25.0, dt=0.01, relative_goal=True,
               disable_goal=True)
CONFIGS = {"box_pushing": BOX_PUSHING, "metaworld": METAWORLD, "delayed": DELAYED,
           "two_basis": TWO_BASIS, "one_basis": ONE_BASIS, "outside": OUTSIDE, "no_goal": NO_GOAL}


def make(config, dtype=F64, **overrides):
    return ProDMP(**{**config, **overrides}, dtype=dtype)


def random_problem(mp: ProDMP, batch=(5,), seed=0, init_time=None):
    gen = torch.Generator().manual_seed(seed)
    params = torch.randn(*batch, mp.num_params, generator=gen, dtype=F64) * 3
    if init_time is None:
        init_time = mp.phase.delay + torch.rand(*batch, generator=gen, dtype=F64) * 0.3 * mp.tau
    init_pos = torch.randn(*batch, mp.num_dof, generator=gen, dtype=F64)
    init_vel = torch.randn(*batch, mp.num_dof, generator=gen, dtype=F64)
    return params, init_time, init_pos, init_vel


def fine_times(mp: ProDMP, init_time: torch.Tensor, span: float, num: int):
    return init_time[..., None] + torch.linspace(0, span, num, dtype=F64)


# ------------------------------------------------------------------ reference


@pytest.mark.parametrize("name", list(CONFIGS))
def test_matches_reference_implementation(name, caplog):
    """Same positions, velocities and position covariance as mp_pytorch 0.1.4."""
    config = CONFIGS[name]
    caplog.set_level(logging.ERROR)
    ours = make(config)
    ref = make_reference(config)
    params, init_time, init_pos, init_vel = random_problem(ours, batch=(4,))
    times = ours.control_times(init_time, 60)
    pos, vel = ours.trajectory(params, init_time, init_pos, init_vel, times)
    ref.update_inputs(times=times, params=params, init_time=init_time, init_pos=init_pos,
                      init_vel=init_vel)
    ref_pos = ref.get_traj_pos()
    ref_vel = ref.get_traj_vel()
    torch.testing.assert_close(pos, ref_pos, rtol=1e-9, atol=1e-9)
    torch.testing.assert_close(vel, ref_vel, rtol=1e-9, atol=1e-8)

    if config.get("disable_goal"):
        return  # the reference computes no covariance with a disabled goal
    gen = torch.Generator().manual_seed(1)
    a = torch.randn(ours.num_params, ours.num_params, generator=gen, dtype=F64)
    scale_tril = torch.linalg.cholesky(a @ a.T / ours.num_params + 0.1 * torch.eye(ours.num_params, dtype=F64))
    sub_times = times[:, ::10]
    ref.update_inputs(times=sub_times, params=params, params_L=scale_tril.expand(4, -1, -1),
                      init_time=init_time, init_pos=init_pos, init_vel=init_vel)
    ref_cov = ref.get_traj_pos_cov(reg=0.0)
    mean, cov = ours.marginal_mean_cov(sub_times, params, scale_tril, init_time, init_pos, init_vel)
    torch.testing.assert_close(cov, ref_cov, rtol=1e-8, atol=1e-10)
    torch.testing.assert_close(mean, ref.get_traj_pos(flat_shape=True), rtol=1e-9, atol=1e-9)


def test_basis_precomputation_matches_reference_grid():
    ours = ProDMPBasis(make(BOX_PUSHING).rbf, alpha=10.0, dt=0.02)
    ref = make_reference(BOX_PUSHING).basis_gn
    torch.testing.assert_close(ours.pos_basis, ref.pc_pos_basis, rtol=1e-9, atol=1e-12)
    torch.testing.assert_close(ours.vel_basis, ref.pc_vel_basis, rtol=1e-9, atol=1e-12)


def test_cumulative_trapezoid_against_closed_form():
    x = torch.linspace(0, 2, 2001, dtype=F64)
    integral = cumulative_trapezoid(torch.cos(x), dx=float(x[1] - x[0]))
    torch.testing.assert_close(integral, torch.sin(x), atol=1e-6, rtol=0)


# ------------------------------------------------------------------ maths


@pytest.mark.parametrize("name", list(CONFIGS))
def test_boundary_conditions_are_exact(name):
    mp = make(CONFIGS[name])
    params, init_time, init_pos, init_vel = random_problem(mp, batch=(3, 2))
    pos, vel = mp.trajectory(params, init_time, init_pos, init_vel, init_time[..., None])
    torch.testing.assert_close(pos[..., 0, :], init_pos, rtol=0, atol=1e-10)
    torch.testing.assert_close(vel[..., 0, :], init_vel, rtol=0, atol=1e-9)


@pytest.mark.parametrize("name", ["box_pushing", "metaworld", "outside", "two_basis", "delayed"])
def test_dmp_ode_holds_in_scaled_time(name):
    """y'' = alpha (beta (g - y) - y') + x(s) sum_i phi_i(x) w_i, beta = alpha / 4, in scaled time.

    Evaluated on grid nodes (where the interpolation is exact) with central differences.
    """
    config = {**CONFIGS[name], "dt": CONFIGS[name]["dt"] / 4}
    mp = make(config)
    params, _, init_pos, init_vel = random_problem(mp, batch=(2,))
    init_time = torch.full((2,), mp.phase.delay, dtype=F64)
    step = mp._grid_step
    h = step
    scaled = torch.arange(40, 600, 20, dtype=F64) * step
    times = (mp.phase.delay + mp.tau * scaled).expand(2, -1)
    def pos(s):
        return mp.trajectory(params, init_time, init_pos, init_vel, mp.phase.delay + mp.tau * s)[0]
    y = pos(scaled.expand(2, -1))
    dy = (pos(scaled + h).expand_as(y) - pos(scaled - h)) / (2 * h)
    ddy = (pos(scaled + h) - 2 * y + pos(scaled - h)) / h**2
    weights = params.unflatten(-1, (mp.num_dof, mp.params_per_dof)) * mp.active_scale
    goal = weights[..., -1] + (init_pos if mp.relative_goal else 0)
    x = mp.phase.phase(times)
    forcing = torch.einsum("bt,btk,bdk->btd", x, mp.rbf(times), weights[..., :-1])
    alpha = config["alpha"]
    rhs = alpha * (alpha / 4 * (goal[:, None, :] - y) - dy) + forcing
    torch.testing.assert_close(ddy, rhs, rtol=0, atol=1e-3 * float(rhs.abs().max()))


@pytest.mark.parametrize("name", list(CONFIGS))
def test_velocity_is_time_derivative_of_position(name):
    """At the midpoints of the grid cells, the slope of the (interpolated) position equals the
    velocity up to O(grid step^2) (here a grid 4x finer than the control step)."""
    mp = make({**CONFIGS[name], "dt": CONFIGS[name]["dt"] / 4})
    params, _, init_pos, init_vel = random_problem(mp, batch=(3,))
    init_time = torch.full((3,), mp.phase.delay, dtype=F64)
    step_t = mp._grid_step * mp.tau
    times = mp.phase.delay + (torch.arange(20, 1200, 28, dtype=F64) + 0.5) * step_t
    h = 1e-6
    fd = (mp.trajectory(params, init_time, init_pos, init_vel, times + h)[0]
          - mp.trajectory(params, init_time, init_pos, init_vel, times - h)[0]) / (2 * h)
    _, vel = mp.trajectory(params, init_time, init_pos, init_vel, times)
    torch.testing.assert_close(vel, fd, rtol=0, atol=1e-3 * float(vel.abs().max()))


def test_velocity_matches_finite_difference_on_fine_grid():
    mp = make(BOX_PUSHING, dt=0.0005)
    params, init_time, init_pos, init_vel = random_problem(mp, batch=(3,))
    times = fine_times(mp, init_time + 0.05, 2.0, 30)
    h = 1e-4
    fd = (mp.trajectory(params, init_time, init_pos, init_vel, times + h)[0]
          - mp.trajectory(params, init_time, init_pos, init_vel, times - h)[0]) / (2 * h)
    _, vel = mp.trajectory(params, init_time, init_pos, init_vel, times)
    torch.testing.assert_close(vel, fd, rtol=0, atol=1e-3 * float(vel.abs().max()))


@pytest.mark.parametrize("name", list(CONFIGS))
def test_linear_in_parameters(name):
    """The public trajectory is affine in the parameters, and the dense map's columns are its
    differences along each parameter (finite differences, exact for an affine map)."""
    mp = make(CONFIGS[name])
    p1, init_time, init_pos, init_vel = random_problem(mp, seed=1)
    p2, *_ = random_problem(mp, seed=2)
    times = mp.control_times(init_time, 50)

    def positions(params):
        return mp.trajectory(params, init_time, init_pos, init_vel, times)[0]

    zero = positions(torch.zeros_like(p1))
    torch.testing.assert_close(positions(2.0 * p1 - 0.5 * p2) - zero,
                               2.0 * (positions(p1) - zero) - 0.5 * (positions(p2) - zero))
    assert float((positions(p1) - zero).abs().max()) > 1e-2  # the parameters move the trajectory
    dense, offset = mp.linear_map(times, init_time, init_pos, init_vel).dense()
    torch.testing.assert_close(offset, ProDMP.flatten_dof_major(zero))
    columns = torch.stack([ProDMP.flatten_dof_major(positions(unit.expand_as(p1))) - offset
                           for unit in torch.eye(mp.num_params, dtype=F64)], dim=-1)
    torch.testing.assert_close(dense, columns, rtol=1e-9, atol=1e-9)


def test_converges_to_goal_with_zero_weights():
    mp = make(BOX_PUSHING)
    goal_value = 0.7
    params = torch.zeros(2, mp.num_params, dtype=F64).unflatten(-1, (7, 9))
    params[..., -1] = goal_value
    params = params.flatten(-2)
    init_time = torch.zeros(2, dtype=F64)
    init_pos = torch.randn(2, 7, dtype=F64)
    times = torch.full((2, 1), 5.5 * mp.tau, dtype=F64)
    pos, vel = mp.trajectory(params, init_time, init_pos, torch.zeros(2, 7, dtype=F64), times)
    goal = goal_value * float(mp.active_scale[-1])
    torch.testing.assert_close(pos[:, 0], torch.full((2, 7), goal, dtype=F64), atol=1e-6, rtol=0)
    assert vel.abs().max() < 1e-5


def test_relative_goal_is_offset_from_start():
    mp = make(METAWORLD)
    params = torch.zeros(1, mp.num_params, dtype=F64)
    init_pos = torch.tensor([[0.1, -0.2, 0.3, 0.5]], dtype=F64)
    times = torch.full((1, 1), 5.9 * mp.tau, dtype=F64)
    pos, _ = mp.trajectory(params, torch.zeros(1, dtype=F64), init_pos, torch.zeros_like(init_pos), times)
    torch.testing.assert_close(pos[:, 0], init_pos, atol=1e-6, rtol=0)


# ------------------------------------------------------------------ Gaussians


def _random_scale_tril(n, seed=3):
    gen = torch.Generator().manual_seed(seed)
    a = torch.randn(n, n, generator=gen, dtype=F64)
    return torch.linalg.cholesky(a @ a.T / n + 0.05 * torch.eye(n, dtype=F64))


@pytest.mark.parametrize("shared", [True, False])
def test_segment_marginals_match_monte_carlo(shared):
    mp = make(BOX_PUSHING)
    batch, num_segments = 3, 4
    loc, init_time, init_pos, init_vel = random_problem(mp, batch=(batch,), init_time=torch.zeros(3, dtype=F64))
    scale_tril = _random_scale_tril(mp.num_params)
    if not shared:
        scale_tril = torch.stack([scale_tril * (1 + 0.3 * i) for i in range(batch)])
    times = mp.control_times(init_time, 100)
    idx = torch.tensor([[3, 20], [20, 45], [45, 70], [70, 99]])
    seg_times = times[:, idx]  # [B, K, 2]
    dist = mp.segment_distribution(seg_times, loc, scale_tril, init_time, init_pos, init_vel, reg=0.0)
    assert dist.batch_shape == (batch, num_segments) and dist.event_shape == (2 * mp.num_dof,)

    num_samples = 40000
    gen = torch.Generator().manual_seed(11)
    noise = torch.randn(num_samples, batch, mp.num_params, generator=gen, dtype=F64)
    samples = loc + torch.einsum("...ij,...j->...i", scale_tril, noise)
    pos, _ = mp.trajectory(samples, init_time, init_pos, init_vel, seg_times.flatten(-2, -1))
    seg_pos = pos.unflatten(-2, (num_segments, 2))  # [S, B, K, 2, D]
    flat = ProDMP.flatten_dof_major(seg_pos)  # [S, B, K, 2D]
    mc_mean = flat.mean(0)
    centred = flat - mc_mean
    mc_cov = torch.einsum("sbki,sbkj->bkij", centred, centred) / (num_samples - 1)
    std = dist.covariance_matrix.diagonal(dim1=-2, dim2=-1).sqrt()
    assert ((mc_mean - dist.mean).abs() / std).max() < 0.05
    scale = std[..., :, None] * std[..., None, :]
    assert ((mc_cov - dist.covariance_matrix).abs() / scale).max() < 0.05
    # log_prob of the sampled boundary positions equals a direct MultivariateNormal.
    direct = torch.distributions.MultivariateNormal(dist.mean, covariance_matrix=dist.covariance_matrix)
    torch.testing.assert_close(dist.log_prob(flat[:5]), direct.log_prob(flat[:5]))


def test_segment_regularisation_and_dense_marginal():
    mp = make(METAWORLD)
    loc, init_time, init_pos, init_vel = random_problem(mp, batch=(2,))
    scale_tril = _random_scale_tril(mp.num_params)
    times = mp.control_times(init_time, 500)[:, [0, 250]]
    raw = mp.marginal_distribution(times, loc, scale_tril, init_time, init_pos, init_vel, reg=0.0)
    reg = mp.marginal_distribution(times, loc, scale_tril, init_time, init_pos, init_vel, reg=1e-2)
    diff = reg.covariance_matrix - raw.covariance_matrix
    max_diag = raw.covariance_matrix.diagonal(dim1=-2, dim2=-1).amax(-1)
    torch.testing.assert_close(diff, 1e-2 * max_diag[:, None, None] * torch.eye(8, dtype=F64))
    # reg_scope="batch": one maximum over both episodes' diagonals
    batch = mp.marginal_distribution(times, loc, scale_tril, init_time, init_pos, init_vel, reg=1e-2,
                                     reg_scope="batch")
    assert max_diag[0] != max_diag[1]
    torch.testing.assert_close(batch.covariance_matrix - raw.covariance_matrix,
                               1e-2 * max_diag.max() * torch.eye(8, dtype=F64).expand(2, 8, 8))
    with pytest.raises(ValueError, match="reg_scope"):
        mp.marginal_distribution(times, loc, scale_tril, init_time, init_pos, init_vel, reg_scope="dof")
    # Dense H Sigma H^T for comparison.
    lmap = mp.linear_map(times, init_time, init_pos, init_vel)
    dense, offset = lmap.dense()
    cov = dense @ (scale_tril @ scale_tril.T) @ dense.transpose(-1, -2)
    torch.testing.assert_close(raw.covariance_matrix, cov)
    torch.testing.assert_close(raw.mean, (dense @ loc[..., None]).squeeze(-1) + offset)
    vel_dist = mp.marginal_distribution(times, loc, scale_tril, init_time, init_pos, init_vel,
                                        reg=0.0, derivative=True)
    _, vel = mp.trajectory(loc, init_time, init_pos, init_vel, times)
    torch.testing.assert_close(vel_dist.mean, ProDMP.flatten_dof_major(vel))


def test_differentiable_wrt_params_boundary_and_times():
    mp = make(dict(num_dof=2, num_basis=3, tau=1.0, alpha=10.0, dt=0.01))
    params, init_time, init_pos, init_vel = random_problem(mp, batch=(2,))
    times = mp.control_times(init_time, 40)[:, 4::8].contiguous()
    inputs = tuple(x.clone().requires_grad_(True) for x in (params, init_time, init_pos, init_vel, times))
    assert torch.autograd.gradcheck(lambda p, t0, y0, dy0, t: mp.trajectory(p, t0, y0, dy0, t), inputs)
    loc = params.clone().requires_grad_(True)
    tril = _random_scale_tril(mp.num_params).requires_grad_(True)
    seg = times[:, :4].unflatten(-1, (2, 2))
    with torch.no_grad():
        value = mp.segment_distribution(seg, loc, tril, init_time, init_pos, init_vel).sample()
    # log-densities of about -3e3 whose derivatives reach 5e3: atol 1e-2 is 2e-6 of them, and
    # central differences in float64 are good to about 1e-3 here at best (at eps 1e-4)
    assert torch.autograd.gradcheck(
        lambda m, L: mp.segment_distribution(seg, m, L, init_time, init_pos, init_vel, reg=0.0)
        .log_prob(value),
        (loc, tril), eps=1e-4, atol=1e-2, rtol=1e-4)


# ------------------------------------------------------------ batching, dtype


def test_batching_over_arbitrary_leading_dims():
    mp = make(METAWORLD)
    params, init_time, init_pos, init_vel = random_problem(mp, batch=(2, 3))
    times = mp.control_times(init_time, 20)
    pos, vel = mp.trajectory(params, init_time, init_pos, init_vel, times)
    assert pos.shape == (2, 3, 20, 4)
    for i in range(2):
        for j in range(3):
            p1, v1 = mp.trajectory(params[i, j], init_time[i, j], init_pos[i, j], init_vel[i, j], times[i, j])
            torch.testing.assert_close(pos[i, j], p1)
            torch.testing.assert_close(vel[i, j], v1)
    # A single time grid broadcasts over the batch.
    shared = mp.trajectory(params, init_time, init_pos, init_vel, times[0, 0])[0]
    torch.testing.assert_close(shared[0, 0], pos[0, 0])


def test_float32_agrees_with_float64():
    mp64 = make(BOX_PUSHING)
    mp32 = make(BOX_PUSHING, dtype=torch.float32)
    params, init_time, init_pos, init_vel = random_problem(mp64)
    times = mp64.control_times(init_time, 100)
    pos64, vel64 = mp64.trajectory(params, init_time, init_pos, init_vel, times)
    args32 = [x.float() for x in (params, init_time, init_pos, init_vel, times)]
    pos32, vel32 = mp32.trajectory(*args32)
    assert pos32.dtype == torch.float32
    torch.testing.assert_close(pos32.double(), pos64, rtol=1e-4, atol=1e-4)
    torch.testing.assert_close(vel32.double(), vel64, rtol=1e-4, atol=1e-3)
    # Converting the module is equivalent to building it in that dtype.
    converted = make(BOX_PUSHING, dtype=torch.float32).to(F64)
    torch.testing.assert_close(converted.trajectory(params, init_time, init_pos, init_vel, times)[0],
                               pos64, rtol=1e-5, atol=1e-5)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device")
def test_cuda_matches_cpu():
    mp = make(BOX_PUSHING)
    params, init_time, init_pos, init_vel = random_problem(mp)
    times = mp.control_times(init_time, 100)
    cpu = mp.trajectory(params, init_time, init_pos, init_vel, times)[0]
    gpu = mp.to("cuda").trajectory(*(x.cuda() for x in (params, init_time, init_pos, init_vel, times)))[0]
    torch.testing.assert_close(gpu.cpu(), cpu)


# ---------------------------------------------------------------- the module


def test_tensordict_module_control_grid_and_keys():
    mp = make(BOX_PUSHING)
    params, init_time, init_pos, init_vel = random_problem(mp, batch=(4,))
    module = ProDMPModule(mp, num_steps=100, in_keys=[("policy", "w"), "t0", "q0", "dq0"],
                          out_keys=[("action", "pos"), ("action", "vel")])
    td = TensorDict({("policy", "w"): params, "t0": init_time[:, None], "q0": init_pos,
                     "dq0": init_vel}, batch_size=[4])
    out = module(td)
    pos, vel = mp.trajectory(params, init_time, init_pos, init_vel, mp.control_times(init_time, 100))
    torch.testing.assert_close(out["action", "pos"], pos)
    torch.testing.assert_close(out["action", "vel"], vel)
    # action k is the desired state at t0 + (k + 1) dt
    first, _ = mp.trajectory(params, init_time, init_pos, init_vel, init_time[:, None] + mp.dt)
    torch.testing.assert_close(out["action", "pos"][:, 0], first[:, 0])
    timed = ProDMPModule(mp, times_key="times")
    td["times"] = init_time[:, None] + torch.tensor([0.1, 0.5], dtype=F64)
    td2 = TensorDict({"mp_params": params, "init_time": init_time, "init_pos": init_pos,
                      "init_vel": init_vel, "times": td["times"]}, batch_size=[4])
    assert timed(td2)["pos"].shape == (4, 2, 7)


# ---------------------------------------------------------------- bad input


@pytest.mark.parametrize(
    "overrides, match",
    [
        ({"num_basis": 0}, "num_basis"),
        ({"tau": 0.0}, "tau"),
        ({"tau": -1.0}, "tau"),
        ({"delay": -0.1}, "delay"),
        ({"dt": 0.0}, "dt"),
        ({"alpha": 0.0}, "alpha"),
        ({"num_dof": 0}, "num_dof"),
        ({"basis_bandwidth_factor": 0.0}, "basis_bandwidth_factor"),
        ({"num_basis_outside": 4}, "num_basis_outside"),
        ({"precompute_length": 0.0}, "precompute_length"),
        ({"disable_goal": True, "disable_weights": True}, "disable_goal"),
        ({"tau": float("nan")}, "tau"),
    ],
)
def test_bad_configuration_is_rejected(overrides, match):
    with pytest.raises(ValueError, match=match):
        make(BOX_PUSHING, **overrides)


def test_bad_inputs_are_rejected():
    mp = make(BOX_PUSHING)
    params, init_time, init_pos, init_vel = random_problem(mp, batch=(2,))
    times = mp.control_times(init_time, 100)
    with pytest.raises(ValueError, match="past the precomputed range"):
        mp.trajectory(params, init_time, init_pos, init_vel, times + 20.0)
    with pytest.raises(ValueError, match="params must have shape"):
        mp.trajectory(params[:, :-1], init_time, init_pos, init_vel, times)
    with pytest.raises(ValueError, match="init_pos must have shape"):
        mp.trajectory(params, init_time, init_pos[:, :3], init_vel, times)
    bad = params.clone()
    bad[0, 3] = float("nan")
    with pytest.raises(ValueError, match="params contains non-finite"):
        mp.trajectory(bad, init_time, init_pos, init_vel, times)
    with pytest.raises(ValueError, match="init_vel contains non-finite"):
        mp.trajectory(params, init_time, init_pos, init_vel * float("inf"), times)
    with pytest.raises(TypeError, match="dtype"):
        mp.trajectory(params.float(), init_time, init_pos, init_vel, times)
    with pytest.raises(ValueError, match="scale_tril must have shape"):
        mp.segment_distribution(times[:, :2].unsqueeze(-2), params, torch.eye(5, dtype=F64),
                                init_time, init_pos, init_vel)
    with pytest.raises(ValueError, match="segment_times"):
        mp.segment_distribution(times[:, :3], params, torch.eye(63, dtype=F64), init_time,
                                init_pos, init_vel)
    delayed = make(DELAYED)
    d_params, _, d_pos, d_vel = random_problem(delayed, batch=(2,))
    early = torch.zeros(2, dtype=F64)
    with pytest.raises(ValueError, match="init_vel must be zero"):
        delayed.trajectory(d_params, early, d_pos, d_vel, delayed.control_times(early, 10))
    with pytest.raises(ValueError, match="num_steps"):
        mp.control_times(init_time, 0)


@pytest.mark.parametrize("contiguous", [True, False])
@pytest.mark.parametrize("shared", [True, False])
def test_segment_distribution_equals_pairwise_marginals(contiguous, shared):
    """The fast segment path (shared boundaries, Sigma blocks) equals the generic marginal."""
    mp = make(METAWORLD)
    loc, init_time, init_pos, init_vel = random_problem(mp, batch=(3,))
    scale_tril = _random_scale_tril(mp.num_params)
    if not shared:
        scale_tril = torch.stack([scale_tril * (0.5 + i) for i in range(3)])
    times = mp.control_times(init_time, 500)
    bounds = torch.arange(25) * 20 + 7
    if contiguous:
        pairs = torch.stack([bounds[:-1], bounds[1:]], -1)
    else:
        pairs = torch.stack([bounds[:-1], bounds[1:] - 3], -1)
    seg_times = times[:, pairs]
    dist = mp.segment_distribution(seg_times, loc, scale_tril, init_time, init_pos, init_vel, reg=0.0)
    L = scale_tril if shared else scale_tril[:, None]
    mean, cov = mp.marginal_mean_cov(seg_times, loc[:, None], L, init_time[:, None],
                                     init_pos[:, None], init_vel[:, None])
    torch.testing.assert_close(dist.mean, mean)
    torch.testing.assert_close(dist.covariance_matrix, cov)


def test_segments_before_the_delay_keep_a_parameter_free_gaussian():
    """Table tennis rests 0.3 s before it moves: a segment there has zero covariance. Its
    regularised Gaussian exists, its likelihood of the resting positions is the same for any
    parameters (ratio 1, no gradient), and segments after the delay are unaffected."""
    mp = ProDMP(**{**PRODMP_PRESETS["table_tennis"], "num_dof": 2}, dtype=torch.float64)
    gen = torch.Generator().manual_seed(0)
    init_pos = torch.randn(2, generator=gen, dtype=torch.float64)
    init_time, init_vel = torch.zeros((), dtype=torch.float64), torch.zeros(2, dtype=torch.float64)
    times = torch.tensor([[0.08, 0.16], [0.4, 0.5]], dtype=torch.float64)  # inside / after the delay
    scale = torch.eye(mp.num_params, dtype=torch.float64)
    rest = mp.flatten_dof_major(init_pos.expand(2, 2))  # the positions while resting
    values = []
    for seed in (1, 2):
        loc = torch.randn(mp.num_params, generator=torch.Generator().manual_seed(seed),
                          dtype=torch.float64).requires_grad_()
        dist = mp.segment_distribution(times, loc, scale, init_time, init_pos, init_vel)
        assert torch.isfinite(dist.covariance_matrix).all()
        inside = dist.log_prob(torch.stack([rest, dist.mean[1].detach()]))[0]
        (grad,) = torch.autograd.grad(inside, loc)
        assert torch.count_nonzero(grad) == 0
        values.append(float(inside.detach()))
        after_cov = dist.covariance_matrix[1]
        expected = mp.marginal_distribution(times[1], loc, scale, init_time, init_pos, init_vel)
        torch.testing.assert_close(after_cov, expected.covariance_matrix)
    assert values[0] == pytest.approx(values[1], rel=1e-12)


@pytest.mark.parametrize("learn", [(True, False), (False, True), (True, True)])
def test_learned_duration_and_delay_match_the_reference(learn):
    """Table tennis as fancy_gym runs it: tau and delay are the first parameters."""
    learn_tau, learn_delay = learn
    config = {**PRODMP_PRESETS["table_tennis"], "num_dof": 3, "tau": 0.8, "delay": 0.1,
              "learn_tau": learn_tau, "learn_delay": learn_delay}
    ours, ref = make(config), make_reference(config)
    assert ours.num_params == 3 * 4 + learn_tau + learn_delay
    gen = torch.Generator().manual_seed(3)
    params = torch.randn(4, ours.num_params, generator=gen, dtype=F64)
    timing = []
    if learn_tau:
        timing.append(torch.tensor([0.8, 1.0, 1.3, 1.5], dtype=F64))
    if learn_delay:
        timing.append(torch.tensor([0.05, 0.1, 0.15, 0.0], dtype=F64))
    params[:, : len(timing)] = torch.stack(timing, -1)
    init_time = torch.zeros(4, dtype=F64)
    init_pos = torch.randn(4, 3, generator=gen, dtype=F64)
    init_vel = torch.zeros(4, 3, dtype=F64)
    times = ours.control_times(init_time, 300)
    pos, vel = ours.trajectory(params, init_time, init_pos, init_vel, times)
    ref.update_inputs(times=times, params=params, init_time=init_time, init_pos=init_pos,
                      init_vel=init_vel)
    torch.testing.assert_close(pos, ref.get_traj_pos(), rtol=1e-9, atol=1e-9)
    torch.testing.assert_close(vel, ref.get_traj_vel(), rtol=1e-9, atol=1e-8)
    # sample 0's timing held fixed (its tau is the grid's) gives sample 0's trajectory
    fixed = make(config, learn_tau=False, learn_delay=False,
                 delay=float(params[0, int(learn_tau)]) if learn_delay else 0.1)
    shape = params[:1, len(timing):]
    fixed_pos, fixed_vel = fixed.trajectory(shape, init_time[:1], init_pos[:1], init_vel[:1], times[:1])
    torch.testing.assert_close(fixed_pos, pos[:1], rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(fixed_vel, vel[:1], rtol=1e-12, atol=1e-12)


def test_learned_timing_is_checked():
    mp = make({**PRODMP_PRESETS["table_tennis"], "learn_tau": True, "learn_delay": True})
    params = torch.zeros(1, mp.num_params, dtype=F64)
    params[0, 0], params[0, 1] = 1.0, -0.1
    zeros = torch.zeros(1, 7, dtype=F64)
    t0 = torch.zeros(1, dtype=F64)
    with pytest.raises(ValueError, match="delay must be >= 0"):
        mp.trajectory(params, t0, zeros, zeros, mp.control_times(t0, 10))
    params[0, 0], params[0, 1] = 0.0, 0.1
    with pytest.raises(ValueError, match="tau must be > 0"):
        mp.trajectory(params, t0, zeros, zeros, mp.control_times(t0, 10))
    with pytest.raises(ValueError, match="not linear in the parameters"):
        mp.marginal_mean_cov(mp.control_times(t0, 10), params, torch.eye(mp.num_params, dtype=F64),
                             t0, zeros, zeros)


def test_bounded_timing_is_clamped_and_its_violation_measured():
    """With bounds, the trajectory uses the timing clamped into them (the black-box clipping)
    and ``timing_violation`` is the summed distance outside."""
    config = {**PRODMP_PRESETS["table_tennis"], "num_dof": 2, "tau": 0.8, "learn_tau": True,
              "learn_delay": True}
    bounded = make(config, tau_bound=(0.8, 1.5), delay_bound=(0.05, 0.15))
    free = make(config)
    gen = torch.Generator().manual_seed(4)
    params = torch.randn(4, bounded.num_params, generator=gen, dtype=F64)
    params[:, 0] = torch.tensor([0.0, 1.0, 2.0, -1.0], dtype=F64)  # tau
    params[:, 1] = torch.tensor([0.1, 0.3, -0.2, 0.05], dtype=F64)  # delay
    clamped = params.clone()
    clamped[:, 0] = torch.tensor([0.8, 1.0, 1.5, 0.8], dtype=F64)
    clamped[:, 1] = torch.tensor([0.1, 0.15, 0.05, 0.05], dtype=F64)
    violation = bounded.timing_violation(params)
    torch.testing.assert_close(violation, torch.tensor([0.8, 0.15, 0.75, 1.8], dtype=F64))
    assert free.timing_violation(params).abs().max() == 0  # no bounds, nothing measured
    t0 = torch.zeros(4, dtype=F64)
    init_pos = torch.randn(4, 2, generator=gen, dtype=F64)
    zeros = torch.zeros(4, 2, dtype=F64)
    times = bounded.control_times(t0, 200)
    pos, vel = bounded.trajectory(params, t0, init_pos, zeros, times)
    ref_pos, ref_vel = free.trajectory(clamped, t0, init_pos, zeros, times)
    torch.testing.assert_close(pos, ref_pos, rtol=0, atol=0)
    torch.testing.assert_close(vel, ref_vel, rtol=0, atol=0)
    with pytest.raises(ValueError, match="tau_bound needs learn_tau=True"):
        make({**config, "learn_tau": False}, tau_bound=(0.8, 1.5))
    with pytest.raises(ValueError, match="tau_bound must be"):
        make(config, tau_bound=(0.0, 1.5))
    with pytest.raises(ValueError, match="delay_bound must be"):
        make(config, delay_bound=(0.2, 0.1))
