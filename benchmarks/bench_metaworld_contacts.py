"""Meta-World control steps per second with the adapter's ``touching_object`` against
Meta-World's own (a Python loop over every contact, run by the reward of 28 of the 50 tasks).

Per task, one env of each kind replays the same scripted-policy actions with noise from the
same seed (so both simulate the same states, contacts included), in interleaved episodes of
500 steps timed in process CPU time. It prints the best-of-repeats steps/s of each and the
median ratio over the episode pairs, ``Meta-World's time / the adapter's time``.

Run: ``python benchmarks/bench_metaworld_contacts.py [--episodes 5]
[--tasks push-v3 pick-place-v3 reach-v3]``.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
import types

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from torchrl_tce.envs import MetaWorldTask  # noqa: E402


def scripted_actions(name: str, seed: int) -> np.ndarray:
    """500 actions of Meta-World's scripted policy for the task, with Gaussian noise."""
    import importlib

    module = importlib.import_module(f"metaworld.policies.sawyer_{name[:-3].replace('-', '_')}_v3_policy")
    policy_cls = next(getattr(module, attr) for attr in dir(module)
                      if attr.startswith("Sawyer") and attr.endswith("Policy"))
    policy, task = policy_cls(), MetaWorldTask(name)
    rng = np.random.default_rng(seed)
    obs, _ = task.reset(seed=seed)
    actions = []
    for _ in range(task.max_episode_steps):
        actions.append(np.clip(policy.get_action(obs) + 0.1 * rng.standard_normal(4), -1, 1))
        obs, *_ = task.step(actions[-1])
    return np.array(actions)


def episode_time(task: MetaWorldTask, actions: np.ndarray, seed: int) -> float:
    start = time.process_time()
    task.reset(seed=seed)
    for action in actions:
        task.step(action)
    return time.process_time() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=5)
    parser.add_argument("--tasks", nargs="+", default=["push-v3", "pick-place-v3", "reach-v3"])
    args = parser.parse_args()
    for name in args.tasks:
        adapter, original = MetaWorldTask(name), MetaWorldTask(name)
        raw = original.env.unwrapped
        raw.touching_object = types.MethodType(type(raw).touching_object, raw)
        times = {"adapter": [], "metaworld": []}
        for episode in range(args.episodes):
            actions = scripted_actions(name, episode)
            times["metaworld"].append(episode_time(original, actions, episode))
            times["adapter"].append(episode_time(adapter, actions, episode))
        steps = len(actions)
        rates = "  ".join(f"{kind} {steps / min(t):7.0f} steps/s" for kind, t in times.items())
        ratio = statistics.median(m / a for m, a in zip(times["metaworld"], times["adapter"]))
        print(f"{name:16s} {rates}  speed-up x{ratio:.2f}")


if __name__ == "__main__":
    main()
