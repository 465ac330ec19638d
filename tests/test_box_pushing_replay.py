"""Replays of the original box pushing task (fixture recorded by scripts/reference/).

Every recorded episode of the original is replayed here from the same seed (which must give the
original's box, target and arm pose) with the same desired joint trajectory, tracked by this
library's controller. The bounds are the tightest that hold, with the measured worst case:

* joints, up to the arm's first contact with itself: 0.01 rad (measured 0.0067);
* joints, whole episode: 0.1 rad (measured 0.089). Two of the 80 episodes pass 0.05 rad
  (0.089 and 0.072 rad), both after link 5 touches the hand. From identical states a single
  2 ms step agrees to 1e-13 (qacc), also in that contact, but its stiff contact (the hand's
  solimp width is 0) makes the solver's answer sensitive to the ~1e-7 differences MuJoCo 3 and
  MuJoCo 2.3 accumulate elsewhere (the box's first settling contact), and the two runs part;
* box position at the end within 1 cm (measured 1.9 mm), yaw within 0.05 rad (measured 0.001);
* per-step rewards within 2 % or 0.05 up to the first self-contact (all steps); over whole
  episodes at least 98 % of the steps per variant (measured worst 98.4 %).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from torchrl_tce.envs.box_pushing import BoxPushingEnv
from torchrl_tce.envs.box_pushing.rewards import rotation_distance

FIXTURE = Path(__file__).parent / "fixtures" / "box_pushing_original.npz"
VARIANTS = {
    "Dense": ("dense", False),
    "RandomInitDense": ("dense", True),
    "TemporalSparse": ("temporal_sparse", False),
    "TemporalSpatialSparse": ("temporal_spatial_sparse", False),
    "RandomInitTemporalSparse": ("temporal_sparse", True),
}


@pytest.fixture(scope="module")
def original() -> dict[str, np.ndarray]:
    with np.load(FIXTURE) as data:
        return {k: data[k] for k in data.files}


def _replay(env: BoxPushingEnv, rec: dict[str, np.ndarray], v: str, i: int) -> dict:
    obs, _ = env.reset(seed=int(rec[f"{v}/seed"][i]))
    robot = {b for b in range(env.model.nbody) if env.model.body(b).name.startswith("panda")}
    out = {"reset_obs": obs, "obs": [], "reward": [], "self_contact": None}
    for t in range(100):
        action = np.clip(
            env.tracking_action(rec[f"{v}/des_pos"][i, t], rec[f"{v}/des_vel"][i, t]), -1, 1
        )
        obs, reward, terminated, _, info = env.step(action)
        assert not terminated
        out["obs"].append(obs)
        out["reward"].append(reward)
        d = env.data
        touching = any(
            env.model.geom_bodyid[c.geom1] in robot and env.model.geom_bodyid[c.geom2] in robot
            and "finger" not in env.model.body(env.model.geom_bodyid[c.geom1]).name
            for c in d.contact[: d.ncon]
        )
        if touching and out["self_contact"] is None:
            out["self_contact"] = t
    out["obs"] = np.array(out["obs"])
    out["reward"] = np.array(out["reward"])
    out["success"] = info["is_success"]
    return out


@pytest.mark.parametrize("variant", list(VARIANTS))
def test_replay_matches_original(original: dict[str, np.ndarray], variant: str) -> None:
    reward_type, random_init = VARIANTS[variant]
    env = BoxPushingEnv(reward_type=reward_type, random_init=random_init)
    seeds = original[f"{variant}/seed"]
    assert len(seeds) >= 16
    joint_errors, reward_ok = [], []
    for i in range(len(seeds)):
        ref_obs = original[f"{variant}/step_obs"][i].astype(np.float64)
        ref_reward = original[f"{variant}/step_reward"][i]
        run = _replay(env, original, variant, i)
        # the seed gives the original's target (static, so the first step shows it exactly)
        np.testing.assert_allclose(run["reset_obs"][21:28], ref_obs[0, 21:28], atol=1e-6)
        error = np.abs(run["obs"][:, :7] - ref_obs[:, :7]).max(axis=1)
        contact = run["self_contact"] if run["self_contact"] is not None else 100
        assert error[:contact].max(initial=0.0) < 0.01, (variant, i, error[:contact].max())
        assert error.max() < 0.1, (variant, i, error.max())
        joint_errors.append(error.max())
        box_error = np.linalg.norm(run["obs"][-1, 14:17] - ref_obs[-1, 14:17])
        assert box_error < 0.01, (variant, i, box_error)
        ref_quat = ref_obs[-1, 17:21] / np.linalg.norm(ref_obs[-1, 17:21])
        assert rotation_distance(run["obs"][-1, 17:21], ref_quat) < 0.05
        ok = np.abs(run["reward"] - ref_reward) <= np.maximum(0.02 * np.abs(ref_reward), 0.05)
        assert ok[:contact].all(), (variant, i, np.flatnonzero(~ok[:contact]))
        reward_ok.append(ok)
        assert run["success"] == bool(original[f"{variant}/success"][i])
    joint_errors = np.array(joint_errors)
    assert np.mean(joint_errors < 0.05) >= 0.85, joint_errors
    assert np.mean(reward_ok) >= 0.98


def test_random_init_reset_matches_original(original: dict[str, np.ndarray]) -> None:
    """Same seed, same box pose and arm pose (the first step barely moves them)."""
    env = BoxPushingEnv(random_init=True)
    for i, seed in enumerate(original["RandomInitDense/seed"]):
        obs, _ = env.reset(seed=int(seed))
        first = original["RandomInitDense/step_obs"][i, 0].astype(np.float64)
        np.testing.assert_allclose(obs[14:17], first[14:17], atol=2e-3)
        assert rotation_distance(obs[17:21], first[17:21] / np.linalg.norm(first[17:21])) < 1e-2
        np.testing.assert_allclose(obs[:7], first[:7], atol=0.05)
