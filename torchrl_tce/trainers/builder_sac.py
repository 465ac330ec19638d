"""Builds SAC with TorchRL's :class:`~torchrl.objectives.SACLoss`: over MP parameters
(``algorithm: sac_mp``, the off-policy episodic ablation: one decision per episode, the context
as the state, the ProDMP parameters as the action, the episode's return as the reward) or step
based (``algorithm: sac``, and ``pink`` with pink action noise during collection)."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict.nn import NormalParamExtractor, TensorDictModule, TensorDictSequential
from torch import nn
from torchrl.envs import EnvBase
from torchrl.modules import MLP, ProbabilisticActor, TanhNormal, ValueOperator
from torchrl.objectives import SACLoss, SoftUpdate

from torchrl_tce.envs import make_env, make_task
from torchrl_tce.modules import ProDMP
from torchrl_tce.modules.init import orthogonal_init_
from torchrl_tce.modules.pink_noise import PinkNoiseModule
from torchrl_tce.modules.prodmp import ProDMPModule
from torchrl_tce.trainers.builder import TaskInfo, make_critic_mlp, make_prodmp, task_info
from torchrl_tce.trainers.config import ACTIVATIONS, DTYPES, RunConfig, episodic_env_kwargs
from torchrl_tce.trainers.interaction import make_step_training_env

__all__ = ["SACComponents", "SACMPComponents", "SACStepComponents", "make_sac", "make_sac_mp", "make_sac_step"]

CONTEXT_KEY = "observation"
PARAMS_KEY = "mp_params"
#: what the replay buffer keeps of an episode (the per-step data is not needed)
TRANSITION_KEYS = (CONTEXT_KEY, PARAMS_KEY, ("next", CONTEXT_KEY), ("next", "reward"),
                   ("next", "done"), ("next", "terminated"))


@dataclass(kw_only=True)
class SACComponents:
    """What both SAC variants build and :class:`~torchrl_tce.trainers.SACTrainer` uses.

    Attributes:
        actor: state -> TanhNormal over the action.
        policy: what a collector runs (starting with the actor).
        qvalue: ``(state, action)`` -> ``state_action_value``.
        loss: TorchRL's :class:`~torchrl.objectives.SACLoss`.
        target_updater: the Polyak update of the target Q-networks.
        device, dtype: where the learner's modules live and their dtype.
        transition_keys: what the replay buffer keeps of a collected transition.
    """

    actor: ProbabilisticActor
    policy: TensorDictSequential
    qvalue: ValueOperator
    loss: SACLoss
    target_updater: SoftUpdate
    device: torch.device
    dtype: torch.dtype
    transition_keys: tuple


@dataclass(kw_only=True)
class SACMPComponents(SACComponents):
    """SAC over MP parameters (see :func:`make_sac_mp`): the actor maps the context to a
    TanhNormal over the MP parameters (``mp_params``, in ``[-sac.action_bound,
    sac.action_bound]``), the policy runs the ProDMP after it, the Q-networks read
    ``(context, mp_params)``, and the loss's target is the scaled return (the episode ends the
    decision problem); a transition is an episode.

    Attributes:
        info: the task's time step, horizon and sizes.
        prodmp: the movement primitive.
    """

    info: TaskInfo
    prodmp: ProDMP
    transition_keys: tuple = TRANSITION_KEYS


def make_sac_mp(cfg: RunConfig, env: EnvBase | None = None,
                device: str | torch.device | None = None) -> SACMPComponents:
    """The SAC-over-MP-parameters components of ``cfg``.

    Example:
        >>> from torchrl_tce.trainers import load_config
        >>> sac = make_sac_mp(load_config("configs/sac_mp_point_mass.yaml"))
        >>> type(sac.loss).__name__, sac.loss.tensor_keys.action
        ('SACLoss', 'mp_params')
    """
    if cfg.algorithm != "sac_mp":
        raise ValueError(f"make_sac_mp builds sac_mp, not {cfg.algorithm!r}")
    if env is None:
        env = make_env(cfg.env.name, **episodic_env_kwargs(cfg))
    info = task_info(env)
    prodmp = make_prodmp(cfg, info)
    num_params = prodmp.num_params
    sc = cfg.sac
    body = _actor_body(cfg, info.context_dim, num_params)
    actor = _tanh_actor(body, CONTEXT_KEY, PARAMS_KEY, -sc.action_bound, sc.action_bound)
    trajectory = ProDMPModule(prodmp, num_steps=info.num_steps,
                              in_keys=[PARAMS_KEY, "init_time", "init_pos", "init_vel"],
                              out_keys=[("action", "pos"), ("action", "vel")])
    policy = TensorDictSequential(actor, trajectory)
    qvalue = ValueOperator(make_critic_mlp(cfg, info.context_dim + num_params),
                           in_keys=[CONTEXT_KEY, PARAMS_KEY], out_keys=["state_action_value"])
    loss = _sac_loss(cfg, actor, qvalue, num_params)
    # every episode is one terminal decision: never bootstrap, whether the task ended by
    # termination or by its time limit
    loss.set_keys(action=PARAMS_KEY, terminated="done")
    loss.make_value_estimator(gamma=1.0)
    device, dtype = _place(cfg, device, loss, policy)
    return SACMPComponents(info=info, prodmp=prodmp, actor=actor, policy=policy, qvalue=qvalue,
                           loss=loss, target_updater=SoftUpdate(loss, tau=sc.tau), device=device,
                           dtype=dtype)


def _tanh_actor(body: nn.Module, in_key, out_key, low, high) -> ProbabilisticActor:
    """``body(in) -> (loc, scale)`` -> TanhNormal over ``[low, high]``."""
    return ProbabilisticActor(
        TensorDictModule(nn.Sequential(body, NormalParamExtractor()), in_keys=[in_key], out_keys=["loc", "scale"]),
        in_keys=["loc", "scale"], out_keys=[out_key], distribution_class=TanhNormal,
        distribution_kwargs={"low": low, "high": high},
    )


def _actor_body(cfg: RunConfig, in_features: int, action_dim: int) -> nn.Module:
    pc = cfg.policy
    body = MLP(in_features=in_features, out_features=2 * action_dim, num_cells=list(pc.hidden),
               activation_class=ACTIVATIONS[pc.activation])
    if pc.init == "orthogonal":
        orthogonal_init_(body, output_gain=0.01)
    return body


def _sac_loss(cfg: RunConfig, actor, qvalue, action_dim: int) -> SACLoss:
    sc = cfg.sac
    target_entropy = -float(action_dim) if sc.target_entropy is None else float(sc.target_entropy)
    return SACLoss(actor, qvalue, num_qvalue_nets=sc.num_qvalue_nets, loss_function="l2",
                   alpha_init=sc.alpha_init, fixed_alpha=sc.fixed_alpha, target_entropy=target_entropy)


def _place(cfg: RunConfig, device, *modules) -> tuple[torch.device, torch.dtype]:
    device = torch.device(device if device is not None else cfg.device)
    dtype = DTYPES[cfg.train.dtype]
    for module in modules:
        module.to(device).to(dtype)  # SafeModule.to takes one argument
    return device, dtype


#: what the replay buffer keeps of a step transition
STEP_TRANSITION_KEYS = ("observation", "action", ("next", "observation"), ("next", "reward"),
                        ("next", "done"), ("next", "terminated"))


@dataclass(kw_only=True)
class SACStepComponents(SACComponents):
    """Step-based SAC (see :func:`make_sac_step`): the actor maps the observation to a
    TanhNormal over the env's action box; for ``pink`` the policy ends with a
    :class:`~torchrl_tce.modules.pink_noise.PinkNoiseModule` that replaces the actor's white
    noise by one pink-noise sequence per episode; the loss bootstraps through truncations with
    ``step.gamma``; a transition is a control step."""

    transition_keys: tuple = STEP_TRANSITION_KEYS


def make_sac_step(cfg: RunConfig, env: EnvBase | None = None,
                  device: str | torch.device | None = None) -> SACStepComponents:
    """The step-based SAC (``sac``) or PINK (``pink``) components of ``cfg``.

    Example:
        >>> from torchrl_tce.trainers import load_config
        >>> sac = make_sac_step(load_config("configs/pink_point_mass.yaml"))
        >>> type(sac.policy[-1]).__name__
        'PinkNoiseModule'
    """
    if cfg.algorithm not in ("sac", "pink"):
        raise ValueError(f"make_sac_step builds sac or pink, not {cfg.algorithm!r}")
    if env is None:
        env = make_step_training_env(cfg.env.name, **dict(cfg.env.task_kwargs))
    obs_dim, action_dim = int(env.observation_spec["observation"].shape[-1]), int(env.action_spec.shape[-1])
    low, high = env.action_spec.space.low.clone(), env.action_spec.space.high.clone()
    actor = _tanh_actor(_actor_body(cfg, obs_dim, action_dim), "observation", "action", low, high)
    modules = [actor]
    if cfg.algorithm == "pink":
        horizon = int(make_task(cfg.env.name, **dict(cfg.env.task_kwargs)).max_episode_steps)
        modules.append(PinkNoiseModule(action_dim, horizon, beta=cfg.step.noise_beta, low=low, high=high))
    policy = TensorDictSequential(*modules)
    qvalue = ValueOperator(make_critic_mlp(cfg, obs_dim + action_dim), in_keys=["observation", "action"],
                           out_keys=["state_action_value"])
    loss = _sac_loss(cfg, actor, qvalue, action_dim)
    loss.make_value_estimator(gamma=cfg.step.gamma)
    device, dtype = _place(cfg, device, loss, policy)
    return SACStepComponents(actor=actor, policy=policy, qvalue=qvalue, loss=loss,
                             target_updater=SoftUpdate(loss, tau=cfg.sac.tau), device=device, dtype=dtype)


def make_sac(cfg: RunConfig, env: EnvBase | None = None,
             device: str | torch.device | None = None) -> SACComponents:
    """:func:`make_sac_mp` or :func:`make_sac_step`, by ``cfg.algorithm``."""
    build = make_sac_mp if cfg.algorithm == "sac_mp" else make_sac_step
    return build(cfg, env=env, device=device)
