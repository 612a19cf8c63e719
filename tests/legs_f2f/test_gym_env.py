"""SceneEnv: the Gymnasium-style wrapper (reset / step / spaces / errors)."""

from __future__ import annotations

import numpy as np
import pytest

from legs_f2f.experts import make_expert
from legs_f2f.scenes import SceneConfigError
from legs_f2f.scenes.gym_env import ACTION_SPACE, POLICY_PERIOD_S, Box, SceneEnv, SceneEnvError
from wbc.messages import EEChunk
from wbc.se3 import mat_to_quat_batch

OBS_KEYS = {"rgb", "eef_pos", "eef_quat_wxyz", "gripper_width", "t"}
INFO_KEYS = {"seed", "done", "success", "failure", "execution_time_s", "t_verdict", "scene_info"}


@pytest.fixture(scope="module")
def env():
    e = SceneEnv("carrot_handover", robot="gripper", image_size=(48, 64))
    yield e
    e.close()


def _hold(obs: dict, n: int = 3) -> dict:
    """An action that keeps the TCP where it is, fingers as they are."""
    return {
        "pos": np.repeat(np.asarray(obs["eef_pos"])[None], n, axis=0),
        "quat_wxyz": np.repeat(np.asarray(obs["eef_quat_wxyz"])[None], n, axis=0),
        "gripper_width": np.full(n, obs["gripper_width"][0]),
    }


def _as_dict(chunk: EEChunk) -> dict:
    return {
        "pos": np.array(chunk.pos),
        "quat_wxyz": mat_to_quat_batch(chunk.T_odom_tcp[:, :3, :3]),
        "gripper_width": np.array(chunk.gripper_width),
    }


def _run_expert(env: SceneEnv, seed: int, as_dict: bool) -> tuple[float, bool, bool, dict, int]:
    obs, info = env.reset(seed=seed)
    expert = make_expert(env.scene.name)
    expert.reset(env.scene, env.T_odom_world_at)
    total, steps = 0.0, 0
    while True:
        chunk = expert.act(obs["t"])
        obs, reward, terminated, truncated, info = env.step(_as_dict(chunk) if as_dict else chunk)
        total += reward
        steps += 1
        if terminated or truncated:
            return total, terminated, truncated, info, steps


@pytest.mark.parametrize(("seed", "as_dict"), [(0, True), (1, False)])
def test_expert_through_env_succeeds(env, seed, as_dict):
    total, terminated, truncated, info, steps = _run_expert(env, seed, as_dict)
    assert info["success"] and info["failure"] is None
    assert terminated and not truncated
    assert total == 1.0  # sparse: one rewarded step
    assert 0.0 < info["execution_time_s"] <= steps * POLICY_PERIOD_S + 1e-9
    assert set(info) == INFO_KEYS
    with pytest.raises(SceneEnvError, match="reset"):
        env.step(
            _hold({"eef_pos": np.zeros(3), "eef_quat_wxyz": [1, 0, 0, 0], "gripper_width": [0.0]})
        )


def test_observation_is_sensed_only_and_fits_its_space(env):
    obs, info = env.reset(seed=2)
    assert set(obs) == OBS_KEYS  # no object pose, velocity, mask, hand plan
    assert not info["done"] and info["seed"] == 2
    for k, space in env.observation_space.items():
        assert space.contains(obs[k]), (k, obs[k] if k != "rgb" else obs[k].shape)
    assert obs["rgb"].shape == (48, 64, 3) and obs["rgb"].dtype == np.uint8
    assert obs["rgb"].std() > 1.0  # a real rendered image, not a blank
    obs2, r, term, trunc, _ = env.step(_hold(obs))
    assert set(obs2) == OBS_KEYS
    assert obs2["t"] == pytest.approx(obs["t"] + POLICY_PERIOD_S)
    assert r == 0.0 and not term and not trunc
    np.testing.assert_allclose(obs2["eef_pos"], obs["eef_pos"], atol=5e-3)  # held still


def test_reset_seed_is_deterministic(env):
    def rollout(seed: int) -> list[dict]:
        obs, _ = env.reset(seed=seed)
        out = [obs]
        for k in range(4):
            a = _hold(obs)
            a["pos"] = a["pos"] + np.array([0.02 * k, 0.0, 0.0])
            obs, *_ = env.step(a)
            out.append(obs)
        return out

    a, b = rollout(5), rollout(5)
    for oa, ob in zip(a, b, strict=True):
        for k in OBS_KEYS:
            np.testing.assert_array_equal(oa[k], ob[k])
    # The scene itself differs with the seed (through the privileged view only).
    env.reset(seed=5)
    p5 = env.scene.target_pose()
    env.reset(seed=6)
    assert not np.allclose(p5, env.scene.target_pose())


def test_reset_without_seed_draws_from_the_seeded_generator(env):
    env.reset(seed=7)
    _, i1 = env.reset()
    env.reset(seed=7)
    _, i2 = env.reset()
    assert i1["seed"] == i2["seed"] and i1["seed"] != 7


@pytest.mark.parametrize(
    ("mutate", "match"),
    [
        (lambda a: a.update(pos=np.full((3, 3), np.nan)), r"action\['pos'\] has a non-finite"),
        (lambda a: a.update(pos=np.zeros((3, 2))), r"'pos'\] must have shape \(N, 3\)"),
        (lambda a: a.update(quat_wxyz=np.zeros((2, 4))), r"'quat_wxyz'\] must have shape \(3, 4\)"),
        (lambda a: a.update(quat_wxyz=np.zeros((3, 4))), "norm"),
        (lambda a: a.update(gripper_width=np.zeros((3, 1))), r"must have shape \(3,\)"),
        (lambda a: a.update(gripper_width=-np.ones(3)), "negative"),
        (lambda a: a.pop("gripper_width"), r"missing \['gripper_width'\]"),
        (lambda a: a.update(velocity=np.zeros(3)), r"unexpected \['velocity'\]"),
        (
            lambda a: a.update(
                pos=np.zeros((0, 3)), quat_wxyz=np.zeros((0, 4)), gripper_width=np.zeros(0)
            ),
            "1..256 points",
        ),
        (lambda a: a.update(pos="abc"), "not a numeric array"),
    ],
)
def test_bad_action_raises_before_stepping(env, mutate, match):
    obs, _ = env.reset(seed=3)
    action = _hold(obs)
    mutate(action)
    with pytest.raises(ValueError, match=match):
        env.step(action)
    assert env.scene.time == obs["t"]  # nothing moved
    env.step(_hold(obs))  # the env is still usable


def test_bad_action_types_and_stale_chunk(env):
    obs, _ = env.reset(seed=3)
    with pytest.raises(ValueError, match="EEChunk or a dict"):
        env.step(np.zeros((3, 3)))
    expert = make_expert("carrot_handover")
    expert.reset(env.scene)
    chunk = expert.act(obs["t"])
    env.step(chunk)
    with pytest.raises(ValueError, match="not newer"):
        env.step(chunk)  # same seq again


def test_spaces_and_construction_errors():
    assert ACTION_SPACE["pos"].contains(np.zeros((7, 3)))
    assert not ACTION_SPACE["pos"].contains(np.zeros((7, 2)))
    assert not ACTION_SPACE["gripper_width"].contains(-np.ones(2))
    assert not Box(shape=(2,), dtype="float64", low=0.0, high=1.0).contains([0.5, np.nan])
    with pytest.raises(ValueError, match="low must be <= high"):
        Box(shape=(1,), dtype="float64", low=1.0, high=0.0)
    with pytest.raises(SceneConfigError, match="valid scenes"):
        SceneEnv("no_such_scene")
    with pytest.raises(SceneConfigError, match="valid robots"):
        SceneEnv("carrot_handover", robot="spot")
    with pytest.raises(SceneConfigError, match="image_size"):
        SceneEnv("carrot_handover", image_size=(8, 8))


def test_ur5e_through_the_whole_body_controller_holds_still():
    """The scene's own robot: obs from the controller's estimate, a hold action keeps the TCP."""
    with SceneEnv("hammer_handover", robot="ur5e", image_size=(32, 32)) as e:
        obs, info = e.reset(seed=0)
        assert set(obs) == OBS_KEYS and not info["done"]
        for _ in range(2):
            nxt, reward, terminated, truncated, _ = e.step(_hold(obs))
            assert reward == 0.0 and not terminated and not truncated
        assert nxt["t"] == pytest.approx(obs["t"] + 2 * POLICY_PERIOD_S)
        np.testing.assert_allclose(nxt["eef_pos"], obs["eef_pos"], atol=0.01)
        assert np.all(np.isfinite(nxt["eef_pos"]))
