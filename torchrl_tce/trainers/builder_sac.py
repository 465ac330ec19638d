"""Builds SAC over MP parameters (``algorithm: sac_mp``), the off-policy episodic ablation:
one decision per episode, the context as the state, the ProDMP parameters as the action,
TorchRL's :class:`~torchrl.objectives.SACLoss` on the episodes' returns."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict.nn import NormalParamExtractor, TensorDictModule, TensorDictSequential
from torch import nn
from torchrl.envs import EnvBase
from torchrl.modules import MLP, ProbabilisticActor, TanhNormal, ValueOperator
from torchrl.objectives import SACLoss, SoftUpdate

from torchrl_tce.envs import make_env
from torchrl_tce.modules import ProDMP
from torchrl_tce.modules.init import orthogonal_init_
from torchrl_tce.modules.prodmp import ProDMPModule
from torchrl_tce.trainers.builder import TaskInfo, make_critic_mlp, make_prodmp, task_info
from torchrl_tce.trainers.config import ACTIVATIONS, DTYPES, RunConfig

__all__ = ["SACMPComponents", "make_sac_mp"]

CONTEXT_KEY = "observation"
PARAMS_KEY = "mp_params"
#: what the replay buffer keeps of an episode (the per-step data is not needed)
TRANSITION_KEYS = (CONTEXT_KEY, PARAMS_KEY, ("next", CONTEXT_KEY), ("next", "reward"),
                   ("next", "done"), ("next", "terminated"))


@dataclass
class SACMPComponents:
    """The SAC-over-MP-parameters pieces of a run (see :func:`make_sac_mp`).

    Attributes:
        info: the task's time step, horizon and sizes.
        prodmp: the movement primitive.
        actor: context -> TanhNormal over the MP parameters (``mp_params``, in
            ``[-sac.action_bound, sac.action_bound]``).
        policy: actor followed by the ProDMP: what a collector runs.
        qvalue: ``(context, mp_params)`` -> ``state_action_value``.
        loss: TorchRL's :class:`~torchrl.objectives.SACLoss` (action key ``mp_params``; the
            episode ends the decision problem, so the target is the scaled return).
        target_updater: the Polyak update of the target Q-networks.
        device, dtype: where the learner's modules live and their dtype.
    """

    info: TaskInfo
    prodmp: ProDMP
    actor: ProbabilisticActor
    policy: TensorDictSequential
    qvalue: ValueOperator
    loss: SACLoss
    target_updater: SoftUpdate
    device: torch.device
    dtype: torch.dtype


def make_sac_mp(cfg: RunConfig, env: EnvBase | None = None,
                device: str | torch.device | None = None) -> SACMPComponents:
    """The SAC-over-MP-parameters components of ``cfg``.

    Example:
        >>> from torchrl_tce.trainers import load_config
        >>> sac = make_sac_mp(load_config("configs/sac_mp_point_mass.yaml"))
        >>> type(sac.loss).__name__, sac.loss.tensor_keys.action
        ('SACLoss', 'mp_params')
    """
    if env is None:
        env = make_env(cfg.env.name, **dict(cfg.env.task_kwargs))
    info = task_info(env)
    prodmp = make_prodmp(cfg, info)
    num_params = prodmp.num_params
    pc, sc = cfg.policy, cfg.sac
    body = MLP(in_features=info.context_dim, out_features=2 * num_params, num_cells=list(pc.hidden),
               activation_class=ACTIVATIONS[pc.activation])
    if pc.init == "orthogonal":
        orthogonal_init_(body, output_gain=0.01)
    actor = ProbabilisticActor(
        TensorDictModule(nn.Sequential(body, NormalParamExtractor()), in_keys=[CONTEXT_KEY],
                         out_keys=["loc", "scale"]),
        in_keys=["loc", "scale"], out_keys=[PARAMS_KEY], distribution_class=TanhNormal,
        distribution_kwargs={"low": -sc.action_bound, "high": sc.action_bound},
    )
    trajectory = ProDMPModule(prodmp, num_steps=info.num_steps,
                              in_keys=[PARAMS_KEY, "init_time", "init_pos", "init_vel"],
                              out_keys=[("action", "pos"), ("action", "vel")])
    policy = TensorDictSequential(actor, trajectory)
    qvalue = ValueOperator(make_critic_mlp(cfg, info.context_dim + num_params),
                           in_keys=[CONTEXT_KEY, PARAMS_KEY], out_keys=["state_action_value"])
    target_entropy = -float(num_params) if sc.target_entropy is None else float(sc.target_entropy)
    loss = SACLoss(actor, qvalue, num_qvalue_nets=sc.num_qvalue_nets, loss_function="l2",
                   alpha_init=sc.alpha_init, fixed_alpha=sc.fixed_alpha,
                   target_entropy=target_entropy)
    # every episode is one terminal decision: never bootstrap, whether the task ended by
    # termination or by its time limit
    loss.set_keys(action=PARAMS_KEY, terminated="done")
    loss.make_value_estimator(gamma=1.0)
    target_updater = SoftUpdate(loss, tau=sc.tau)
    device = torch.device(device if device is not None else cfg.device)
    dtype = DTYPES[cfg.train.dtype]
    loss.to(device=device, dtype=dtype)
    policy.to(device=device, dtype=dtype)
    return SACMPComponents(info=info, prodmp=prodmp, actor=actor, policy=policy, qvalue=qvalue,
                           loss=loss, target_updater=target_updater, device=device, dtype=dtype)
