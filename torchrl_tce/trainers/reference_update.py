"""The reference update loop: what :meth:`TCETrainer.update` computes, the straightforward way.

As TorchRL's PPO examples: the batch's entries go into replay buffers and every minibatch is a
tensordict handed to the loss's entry points (``critic_loss``, ``actor_loss``), which redo the
per-batch work (input normalisation, segment basis, checks) each epoch. The default path of
:meth:`TCETrainer.update` does that work once and draws the same minibatches (the same sampler
and random numbers), so both give the same parameters; this one is kept for the tests and
``benchmarks/bench_update.py``.
"""

from __future__ import annotations

from typing import Any

from tensordict import TensorDictBase

# ``trainer`` below is a ``TCETrainer`` (trainers/tce.py, which imports this module).


def _buffers(trainer: Any):
    if getattr(trainer, "_reference_buffers", None) is None:
        cfg, episodes = trainer.cfg, trainer.cfg.train.episodes_per_iter
        trainer._reference_buffers = (trainer._minibatch_buffer(episodes, cfg.critic.minibatches),
                                      trainer._minibatch_buffer(episodes, cfg.policy.minibatches))
    return trainer._reference_buffers


def reference_update(trainer: Any, batch: TensorDictBase) -> dict[str, float]:
    """Critic epochs then policy epochs on a prepared batch (the schedulers are not stepped)."""
    cfg, loss_module = trainer.cfg, trainer.loss
    keys = loss_module.tensor_keys
    critic_buffer, policy_buffer = _buffers(trainer)
    stats: dict[str, float] = {}
    critic_buffer.empty()
    critic_buffer.extend(batch.select(*trainer.critic.in_keys, keys.value_target, keys.valid))
    critic_params = list(trainer.critic.parameters())
    for _ in range(cfg.critic.epochs):
        for minibatch in critic_buffer:
            loss = loss_module.critic_loss(minibatch)["loss_critic"]
            trainer._step(trainer.critic_opt, loss, critic_params)
            stats["loss_critic"] = float(loss.detach())
    policy_buffer.empty()
    policy_buffer.extend(batch.select(
        *loss_module.actor_network.in_keys, keys.loc, keys.scale_tril, keys.action, keys.init_time,
        keys.init_pos, keys.init_vel, keys.segment_index, keys.segment_advantage,
        keys.segment_valid, keys.old_segment_log_prob))
    policy_params = list(trainer.policy_net.parameters())
    out = None
    for _ in range(cfg.policy.epochs):
        for minibatch in policy_buffer:
            out = loss_module.actor_loss(minibatch)
            trainer._step(trainer.policy_opt, trainer._policy_total(out), policy_params)
    return {**stats, **trainer._policy_stats(out)}
