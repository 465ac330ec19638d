"""Typed configuration of a TCE training run (loaded from YAML with OmegaConf, validated)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from omegaconf import MISSING, OmegaConf
from omegaconf.errors import OmegaConfBaseException


@dataclass
class EnvConfig:
    name: str = MISSING
    num_workers: int = 2
    task_kwargs: dict[str, Any] = field(default_factory=dict)


@dataclass
class MPConfig:
    num_basis: int = 8
    tau: float = 2.0
    delay: float = 0.0
    alpha_phase: float = 3.0
    alpha: float = 10.0
    basis_bandwidth_factor: float = 3.0
    num_basis_outside: int = 0
    weights_scale: float = 1.0
    goal_scale: float = 1.0
    auto_scale_basis: bool = True
    relative_goal: bool = False
    disable_goal: bool = False


@dataclass
class PolicyConfig:
    hidden: list[int] = field(default_factory=lambda: [128, 128])
    activation: str = "tanh"
    contextual_cov: bool = False
    init_std: float = 1.0
    min_std: float = 1e-5
    lr: float = 3e-4
    weight_decay: float = 0.0  # Adam's weight_decay
    epochs: int = 50
    minibatches: int = 1
    # weights at the start: "default" (PyTorch's Linear init; the mean head U(-1e-3, 1e-3)) or
    # "orthogonal" (gain sqrt(2) on the hidden layers, 0.01 on the mean head); zero biases in
    # both. The covariance always starts at init_std (softplus diagonal + min_std).
    init: str = "default"


@dataclass
class CriticConfig:
    hidden: list[int] = field(default_factory=lambda: [256, 256])
    activation: str = "tanh"
    lr: float = 1e-3
    weight_decay: float = 0.0  # Adam's weight_decay
    epochs: int = 50
    minibatches: int = 1
    # "default" (PyTorch's Linear init) or "orthogonal" (gain sqrt(2) on the hidden layers,
    # 1 on the output layer, zero biases)
    init: str = "default"


@dataclass
class ProjectionConfig:
    name: str = "kl"
    eps_mean: float = 0.05
    eps_cov: float = 5e-4
    trust_region_coef: float = 1.0
    # entropy control of the projected policy (docs/design.md): a lower bound on its entropy
    # (nats, whole Gaussian) scheduled over the iterations; "none" switches it off
    entropy_schedule: str = "none"
    entropy_target: float | None = None
    # start of the linear / exponential schedule; null: the initial policy's entropy
    entropy_initial: float | None = None
    # KL only: per-row eigenvalues on a CPU thread pool (helps contextual covariances only;
    # benchmarks/bench_projection.py)
    cpu_thread_pool: bool = False


@dataclass
class SegmentConfig:
    num_boundaries: int = 25
    mode: str = "fixed"


@dataclass
class AdvantageConfig:
    gamma: float = 1.0
    lmbda: float = 0.95
    mode: str = "value_subtraction"
    normalize: bool = True


@dataclass
class TrainConfig:
    total_env_steps: int = MISSING
    episodes_per_iter: int = 16
    entropy_coef: float = 0.0
    segment_reg: float = 1e-4
    # learning rates decay linearly from 1 to lr_final_factor over lr_schedule_iters iterations
    # (null: the run's iterations) and stay there
    lr_final_factor: float = 0.01
    lr_schedule_iters: int | None = None
    max_grad_norm: float | None = None
    # the learner's networks, projection and losses ("float32" or "float64"); collected batches
    # are cast on arrival, collection and evaluation always run a float32 copy of the policy
    dtype: str = "float32"


@dataclass
class EvalConfig:
    every_iters: int = 10
    episodes: int = 10
    # after the last iteration: deterministic episodes on fixed contexts (0 = skip),
    # written to final_eval.json
    final_episodes: int = 50
    final_seed: int = 777


@dataclass
class LogConfig:
    out_dir: str = "runs/${experiment}"
    logger: str = "csv"
    checkpoint_every_iters: int = 10
    progress_bar: bool = True


@dataclass
class RunConfig:
    experiment: str = MISSING
    seed: int = 0
    device: str = "cpu"
    resume: bool = False
    env: EnvConfig = field(default_factory=EnvConfig)
    mp: MPConfig = field(default_factory=MPConfig)
    policy: PolicyConfig = field(default_factory=PolicyConfig)
    critic: CriticConfig = field(default_factory=CriticConfig)
    projection: ProjectionConfig = field(default_factory=ProjectionConfig)
    segments: SegmentConfig = field(default_factory=SegmentConfig)
    advantage: AdvantageConfig = field(default_factory=AdvantageConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)
    log: LogConfig = field(default_factory=LogConfig)


ACTIVATIONS: dict[str, type[torch.nn.Module]] = {
    "tanh": torch.nn.Tanh, "relu": torch.nn.ReLU, "elu": torch.nn.ELU, "silu": torch.nn.SiLU,
    "leaky_relu": torch.nn.LeakyReLU,  # negative slope 0.01, as torch.nn.functional.leaky_relu
}
DTYPES: dict[str, torch.dtype] = {"float32": torch.float32, "float64": torch.float64}
INITS = ("default", "orthogonal")
ENTROPY_SCHEDULES = ("none", "constant", "linear", "exponential")
LOGGERS = ("csv", "tensorboard", "wandb", "none")


class ConfigError(ValueError):
    """A configuration value is missing, of the wrong type or out of range."""


def _require(condition: bool, field_name: str, message: str) -> None:
    if not condition:
        raise ConfigError(f"config field '{field_name}': {message}")


def validate(cfg: RunConfig) -> RunConfig:
    """Range checks that the schema's types cannot express; errors name the field."""
    _require(cfg.env.num_workers >= 0, "env.num_workers", "must be >= 0 (0 = in the main process)")
    _require(cfg.train.total_env_steps > 0, "train.total_env_steps", "must be > 0")
    _require(cfg.train.episodes_per_iter >= 1, "train.episodes_per_iter", "must be >= 1")
    workers = max(cfg.env.num_workers, 1)
    _require(cfg.train.episodes_per_iter % workers == 0, "train.episodes_per_iter",
             f"must be a multiple of env.num_workers={cfg.env.num_workers}")
    _require(0 < cfg.train.lr_final_factor <= 1, "train.lr_final_factor", "must be in (0, 1]")
    _require(cfg.train.lr_schedule_iters is None or cfg.train.lr_schedule_iters >= 1,
             "train.lr_schedule_iters", "must be >= 1 or null (null = the run's iterations)")
    _require(cfg.train.dtype in DTYPES, "train.dtype", f"must be one of {sorted(DTYPES)}")
    _require(cfg.train.entropy_coef >= 0, "train.entropy_coef", "must be >= 0")
    _require(cfg.train.segment_reg >= 0, "train.segment_reg", "must be >= 0")
    _require(cfg.train.max_grad_norm is None or cfg.train.max_grad_norm > 0, "train.max_grad_norm",
             "must be > 0 or null")
    for name, net in (("policy", cfg.policy), ("critic", cfg.critic)):
        _require(net.lr > 0, f"{name}.lr", "must be > 0")
        _require(net.weight_decay >= 0, f"{name}.weight_decay", "must be >= 0")
        _require(net.init in INITS, f"{name}.init", f"must be one of {INITS}")
        _require(net.epochs >= 0, f"{name}.epochs", "must be >= 0")
        _require(net.minibatches >= 1, f"{name}.minibatches", "must be >= 1")
        _require(len(net.hidden) > 0 and all(h > 0 for h in net.hidden), f"{name}.hidden",
                 "must be a non-empty list of positive sizes")
        _require(net.activation in ACTIVATIONS, f"{name}.activation", f"must be one of {sorted(ACTIVATIONS)}")
    _require(cfg.policy.init_std > cfg.policy.min_std >= 0, "policy.init_std",
             "must be > policy.min_std >= 0")
    _require(cfg.projection.eps_mean > 0, "projection.eps_mean", "must be > 0")
    _require(cfg.projection.eps_cov > 0, "projection.eps_cov", "must be > 0")
    _require(cfg.projection.entropy_schedule in ENTROPY_SCHEDULES, "projection.entropy_schedule",
             f"must be one of {ENTROPY_SCHEDULES}")
    _require(cfg.projection.entropy_schedule == "none" or cfg.projection.entropy_target is not None,
             "projection.entropy_target", "must be set when projection.entropy_schedule is used")
    _require(not cfg.projection.cpu_thread_pool or cfg.projection.name == "kl",
             "projection.cpu_thread_pool", "applies to projection.name=kl only")
    _require(cfg.segments.num_boundaries >= 2, "segments.num_boundaries", "must be >= 2")
    _require(0 < cfg.advantage.gamma <= 1, "advantage.gamma", "must be in (0, 1]")
    _require(0 <= cfg.advantage.lmbda <= 1, "advantage.lmbda", "must be in [0, 1]")
    _require(cfg.eval.every_iters >= 0, "eval.every_iters", "must be >= 0 (0 = never)")
    _require(cfg.eval.episodes >= 1, "eval.episodes", "must be >= 1")
    _require(cfg.eval.final_episodes >= 0, "eval.final_episodes", "must be >= 0 (0 = skip)")
    _require(cfg.log.logger in LOGGERS, "log.logger", f"must be one of {LOGGERS}")
    _require(cfg.log.checkpoint_every_iters >= 1, "log.checkpoint_every_iters", "must be >= 1")
    _check_device(cfg.device)
    return cfg


def _check_device(name: str) -> None:
    """The learner's device must exist on this machine (the collectors always run on CPU)."""
    try:
        device = torch.device(name)
    except (RuntimeError, TypeError) as err:
        raise ConfigError(f"config field 'device': {name!r} is not a torch device ({err})") from None
    if device.type == "cpu":
        return
    backend = getattr(torch, device.type, None)
    available = backend is not None and hasattr(backend, "is_available") and backend.is_available()
    if device.type == "mps":
        available = torch.backends.mps.is_available()
    _require(available, "device", f"{name!r} is not available on this machine")
    if device.index is not None and hasattr(backend, "device_count"):
        _require(device.index < backend.device_count(), "device",
                 f"{name!r}: only {backend.device_count()} {device.type} device(s) here")


def load_config(path: str | Path | None = None, overrides: list[str] | None = None) -> RunConfig:
    """Schema defaults <- YAML file <- ``key=value`` overrides, then :func:`validate`."""
    try:
        cfg = OmegaConf.structured(RunConfig)
        if path is not None:
            path = Path(path)
            if not path.is_file():
                raise ConfigError(f"config file not found: {path}")
            cfg = OmegaConf.merge(cfg, OmegaConf.load(path))
        if overrides:
            cfg = OmegaConf.merge(cfg, OmegaConf.from_dotlist(list(overrides)))
        obj: RunConfig = OmegaConf.to_object(cfg)  # resolves ${...} and checks required fields
    except OmegaConfBaseException as err:
        raise ConfigError(f"invalid config: {err}") from err
    return validate(obj)


def to_dict(cfg: RunConfig) -> dict[str, Any]:
    return OmegaConf.to_container(OmegaConf.structured(cfg), resolve=True)
