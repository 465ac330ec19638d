"""ProDMP speed against the reference implementation (mp_pytorch 0.1.4), same jobs, same run.

Jobs (float64, CPU):
  (a) mean trajectories (positions and velocities) for 256 weight vectors, 7 DoF, 8 basis + goal,
      T = 100 control steps;
  (b) log-likelihood of 24 segment pairs for 256 trajectories under a full-covariance weight
      Gaussian (the TCE likelihood), forward and forward + backward;
  (c) basis precomputation (box pushing grid, 601 points, and Meta-World grid, 2401 points).

Run: python benchmarks/bench_prodmp.py [--threads N] [--repeats R]
"""

from __future__ import annotations

import argparse
import logging
import statistics
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from tests.prodmp_reference import make_reference  # noqa: E402  (the same oracle as the tests)
from torchrl_tce.modules import ProDMP  # noqa: E402
from torchrl_tce.modules.prodmp import PRODMP_PRESETS  # noqa: E402

BOX_PUSHING = dict(PRODMP_PRESETS["box_pushing"])
METAWORLD = dict(PRODMP_PRESETS["metaworld"])
F64 = torch.float64


def timeit(fn, repeats: int, warmup: int = 2) -> float:
    for _ in range(warmup):
        fn()
    samples = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        samples.append(time.perf_counter() - start)
    return statistics.median(samples) * 1e3


def problem(batch=256, num_segments=24, seed=0):
    gen = torch.Generator().manual_seed(seed)
    mp = ProDMP(**BOX_PUSHING, dtype=F64)
    n = mp.num_params
    loc = torch.randn(batch, n, generator=gen, dtype=F64)
    a = torch.randn(n, n, generator=gen, dtype=F64)
    scale_tril = torch.linalg.cholesky(a @ a.T / n + 0.1 * torch.eye(n, dtype=F64)).expand(batch, n, n)
    init_time = torch.zeros(batch, dtype=F64)
    init_pos = torch.randn(batch, 7, generator=gen, dtype=F64)
    init_vel = torch.zeros(batch, 7, dtype=F64)
    times = mp.control_times(init_time, 100)
    # reference segment scheme: 25 boundaries, stride 4, offset 2
    bounds = torch.arange(25) * 4 + 2
    seg_times = torch.stack([times[:, bounds[:-1]], times[:, bounds[1:]]], dim=-1)  # [B, 24, 2]
    return mp, loc, scale_tril.contiguous(), init_time, init_pos, init_vel, times, seg_times


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=20)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    logging.disable(logging.WARNING)  # the reference logs on every construction
    mp, loc, scale_tril, init_time, init_pos, init_vel, times, seg_times = problem()
    ref = make_reference(BOX_PUSHING)
    batch, num_segments = seg_times.shape[:2]
    rows = []

    # (a) mean trajectories
    ours_a = timeit(lambda: mp.trajectory(loc, init_time, init_pos, init_vel, times), args.repeats)

    def ref_traj():
        ref.update_inputs(times=times, params=loc, init_time=init_time, init_pos=init_pos,
                          init_vel=init_vel)
        ref.get_traj_pos()
        ref.get_traj_vel()

    ref_a = timeit(ref_traj, args.repeats)
    rows.append(("(a) mean pos+vel, 256 x 7 DoF x T=100", ours_a, ref_a))

    # (b) segment log-likelihood, forward and forward+backward
    with torch.no_grad():
        values = mp.segment_distribution(seg_times, loc, scale_tril, init_time, init_pos,
                                         init_vel).sample()

    def ours_loglik(backward: bool):
        m = loc.clone().requires_grad_(backward)
        L = scale_tril.clone().requires_grad_(backward)
        logp = mp.segment_distribution(seg_times, m, L, init_time, init_pos, init_vel).log_prob(values)
        if backward:
            logp.sum().backward()

    k_shape = (batch, num_segments)

    def ref_loglik(backward: bool):
        m = loc.clone().requires_grad_(backward)
        L = scale_tril.clone().requires_grad_(backward)
        ref.update_inputs(times=seg_times, params=m[:, None].expand(*k_shape, -1),
                          params_L=L[:, None].expand(*k_shape, -1, -1),
                          init_time=init_time[:, None].expand(k_shape),
                          init_pos=init_pos[:, None].expand(*k_shape, -1),
                          init_vel=init_vel[:, None].expand(*k_shape, -1))
        mean = ref.get_traj_pos(flat_shape=True)
        cov = ref.get_traj_pos_cov(reg=1e-4)
        logp = torch.distributions.MultivariateNormal(mean, covariance_matrix=cov).log_prob(values)
        if backward:
            logp.sum().backward()

    def ours_shared(backward: bool):
        # TCE default: one learned covariance and the same segment times for every episode.
        m = loc.clone().requires_grad_(backward)
        L = scale_tril[0].clone().requires_grad_(backward)
        logp = mp.segment_distribution(seg_times[0], m, L, init_time[0], init_pos, init_vel).log_prob(values)
        if backward:
            logp.sum().backward()

    rows.append(("(b) 24 segment log-probs, 256 traj, fwd", timeit(lambda: ours_loglik(False), args.repeats),
                 timeit(lambda: ref_loglik(False), max(3, args.repeats // 4))))
    rows.append(("(b) 24 segment log-probs, 256 traj, fwd+bwd", timeit(lambda: ours_loglik(True), args.repeats),
                 timeit(lambda: ref_loglik(True), max(3, args.repeats // 4))))

    ref_shared = rows[-2][2], rows[-1][2]
    rows.append(("(b) same, shared cov + times, fwd", timeit(lambda: ours_shared(False), args.repeats),
                 ref_shared[0]))
    rows.append(("(b) same, shared cov + times, fwd+bwd", timeit(lambda: ours_shared(True), args.repeats),
                 ref_shared[1]))

    # (c) basis precomputation
    from mp_pytorch.basis_gn import ProDMPBasisGenerator
    from mp_pytorch.phase_gn import ExpDecayPhaseGenerator

    for name, config in (("box pushing, 601 pts", BOX_PUSHING), ("Meta-World, 2401 pts", METAWORLD)):
        ours_c = timeit(lambda c=config: ProDMP(**c, dtype=F64), args.repeats)

        def ref_basis(c=config):
            phase = ExpDecayPhaseGenerator(tau=c["tau"], alpha_phase=c["alpha_phase"], dtype=F64)
            ProDMPBasisGenerator(phase, num_basis=c["num_basis"],
                                 basis_bandwidth_factor=c["basis_bandwidth_factor"], dt=c["dt"],
                                 alpha=c["alpha"], dtype=F64)

        rows.append((f"(c) basis precompute, {name}", ours_c, timeit(ref_basis, 3, warmup=1)))

    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads, float64, CPU")
    print(f"{'job':48s} {'torchrl_tce ms':>15s} {'mp_pytorch ms':>14s} {'speed-up':>9s}")
    for name, ours, theirs in rows:
        print(f"{name:48s} {ours:15.3f} {theirs:14.3f} {theirs / ours:8.1f}x")


if __name__ == "__main__":
    main()
