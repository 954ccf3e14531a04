import csv
import math
import os

import numpy as np
import pytest
import torch

import rock
import train


def test_gae_by_hand_with_a_timeout_and_a_terminal():
    rewards = np.array([[1.0], [2.0], [3.0]])
    values = np.array([[0.5], [1.0], [1.5]])
    next_values = np.array([[1.0], [2.0], [9.0]])        # step 1 cut off (V = 2.0), step 2 terminal (ignored)
    terminated = np.array([[0.0], [0.0], [1.0]])
    truncated = np.array([[0.0], [1.0], [0.0]])
    advantages, returns = train.compute_gae(rewards, values, next_values, terminated, truncated, 0.9, 0.5)
    # t=2: 3 + 0 - 1.5 = 1.5; t=1: 2 + 0.9 x 2.0 - 1.0 = 2.8 (no carry past the cut); t=0: 1 + 0.9 - 0.5 + 0.45 x 2.8
    assert np.allclose(advantages[:, 0], [2.66, 2.8, 1.5])
    assert np.allclose(returns[:, 0], [3.16, 3.8, 3.0])


def test_ppo_loss_by_hand():
    log_prob0, log_prob1 = -0.5 * math.log(2 * math.pi), -0.5 - 0.5 * math.log(2 * math.pi)
    loss, parts = train.ppo_loss(
        mean=torch.zeros(2, 1), log_std=torch.zeros(1), value=torch.tensor([1.0, 0.0]),
        actions=torch.tensor([[0.0], [1.0]]),
        old_log_prob=torch.tensor([log_prob0 - math.log(1.5), log_prob1 - math.log(0.5)]),   # ratios 1.5, 0.5
        old_value=torch.tensor([0.5, 0.0]), advantages=torch.tensor([1.0, 1.0]), returns=torch.tensor([2.0, 0.1]),
        clip=0.2, value_coef=1.0, entropy_coef=0.01)
    assert parts["policy_loss"] == pytest.approx(-(1.2 + 0.5) / 2)           # ratio 1.5 clipped to 1.2
    assert parts["value_loss"] == pytest.approx((1.69 + 0.01) / 2)           # clipped value 0.7 is worse: 1.3^2
    assert parts["entropy"] == pytest.approx(0.5 + 0.5 * math.log(2 * math.pi))
    assert loss.item() == pytest.approx(-0.85 + 0.85 - 0.01 * parts["entropy"], abs=1e-6)   # float32


def tiny(tmp_path, **kw):
    return train.TrainConfig(**{"total_steps": 2 * 4 * 16, "num_envs": 4, "steps_per_env": 16, "num_workers": 2,
                                "checkpoint_every": 1, "run_dir": str(tmp_path / "run"), **kw})


def test_tiny_training_checkpoints_loads_and_resumes(tmp_path):
    result = train.train(tiny(tmp_path))
    assert result["iteration"] == 2 and os.path.exists(result["checkpoint"])
    assert not os.path.exists(result["checkpoint"] + ".tmp")
    assert os.path.exists(tmp_path / "run" / "learning_curve.png")
    policy = train.load_policy(result["checkpoint"])
    action = policy(np.zeros(rock.OBS_SIZE, np.float32))
    assert action.shape == (1,) and -1 <= action[0] <= 1
    with pytest.raises(ValueError, match="shape"):
        policy(np.zeros(44, np.float32))
    resumed = train.train(tiny(tmp_path, total_steps=3 * 4 * 16, resume=result["checkpoint"]))
    assert resumed["iteration"] == 3 and resumed["steps"] == 3 * 64
    rows = list(csv.DictReader(open(tmp_path / "run" / "log.csv")))
    assert [int(r["iteration"]) for r in rows] == [1, 2, 3]


def test_same_seed_same_first_iteration_losses(tmp_path):
    a = train.train(tiny(tmp_path / "a", total_steps=64))["first_losses"]
    b = train.train(tiny(tmp_path / "b", total_steps=64))["first_losses"]
    c = train.train(tiny(tmp_path / "c", total_steps=64, seed=1))["first_losses"]
    assert a == b
    assert a != c


def test_wrong_shape_checkpoint_raises(tmp_path):
    result = train.train(tiny(tmp_path, total_steps=64, hidden="32,16"))
    with pytest.raises(ValueError, match=r"hidden layers \(32, 16\)"):
        train.load_policy(result["checkpoint"])
    with pytest.raises(ValueError, match="hidden layers"):
        train.train(tiny(tmp_path, total_steps=128, resume=result["checkpoint"]))
    state = torch.load(result["checkpoint"], weights_only=False)
    state["obs_spec"] = state["obs_spec"][:-1]
    torch.save(state, tmp_path / "other_obs.pt")
    with pytest.raises(ValueError, match="observation definition"):
        train.load_policy(tmp_path / "other_obs.pt", hidden=(32, 16))


def test_behaviour_clone_fits_the_projection_controller():
    env = rock.RockEnv(coast_steps=0)
    obs, _ = env.reset(seed=2)
    controller = rock.ProjectionController()
    rows, labels = [], []
    for _ in range(400):
        action = controller(obs)
        rows.append(obs)
        labels.append(action)
        obs, *_ = env.step(action)
    env.close()
    torch.manual_seed(0)
    model = train.ActorCritic()
    obs_array, actions = np.array(rows, np.float32), np.array(labels, np.float32)
    with torch.no_grad():
        before = float(((model.actor(torch.as_tensor(obs_array)).clamp(-1, 1) - torch.as_tensor(actions)) ** 2).mean())
    after = train.behaviour_clone(model, obs_array, actions, epochs=40)
    assert after < 0.1 * before and after < 0.02


def test_ship_keeps_the_policy_and_drops_the_optimiser(tmp_path):
    result = train.train(tiny(tmp_path, total_steps=64))
    shipped = train.ship(result["checkpoint"], str(tmp_path / "policy.pt"))
    assert os.path.getsize(shipped) < 0.5 * os.path.getsize(result["checkpoint"])
    full, slim = train.load_policy(result["checkpoint"]), train.load_policy(shipped)
    obs = np.random.default_rng(0).uniform(-1, 1, rock.OBS_SIZE).astype(np.float32)
    assert np.array_equal(full(obs), slim(obs))


def test_reward_override_names_are_checked():
    assert train.reward_weights(train.TrainConfig(reward="misalignment=-20"))["misalignment"] == -20.0
    with pytest.raises(ValueError, match="speed"):
        train.reward_weights(train.TrainConfig(reward="speed=1"))


def test_critic_warmup_leaves_the_actor_as_it_was(tmp_path):
    torch.manual_seed(0)
    initial = train.ActorCritic(init_std=0.5)        # the seed-0 network train() builds first
    result = train.train(tiny(tmp_path, total_steps=64, critic_warmup_iterations=1, init_std=0.5))
    state = torch.load(result["checkpoint"], weights_only=False)["model"]
    for name, value in initial.state_dict().items():
        if name.startswith("actor") or name == "log_std":
            assert torch.equal(state[name], value), name
    assert not torch.equal(state["critic.0.weight"], initial.state_dict()["critic.0.weight"])


def test_projection_actions_match_the_projection_controller():
    rng = np.random.default_rng(3)
    env = rock.RockEnv(terrain="flat", coast_steps=0)
    try:
        obs, _ = env.reset(seed=2)
        batch = []
        for _ in range(200):
            obs, *_ = env.step(rng.uniform(-1, 1, 1))
            batch.append(obs)
    finally:
        env.close()
    batch = np.array(batch)
    expected = np.array([rock.ProjectionController()(o) for o in batch])       # fresh, so kd plays no part
    np.testing.assert_allclose(train.projection_actions(batch), expected, atol=1e-6)
    assert 0.05 < np.mean(np.abs(expected) == 1.0) < 0.95                     # both saturated and linear cases
    # The smooth teacher, by hand for motor angle 0 and projection angle e: kp e / 21 clipped, and within 0.5 rad
    # of e = +-pi at most (pi - |e|) / 0.5 in size.
    col = rock.OBS_INDEX
    errors = np.array([0.2, -0.5, 2.0, np.pi - 0.25, np.pi - 0.05, -np.pi + 0.05])
    frames = np.zeros((len(errors), rock.OBS_SIZE), np.float32)
    frames[:, col["cos_motor_angle"]] = 1.0
    frames[:, col["sin_projection_angle"]], frames[:, col["cos_projection_angle"]] = np.sin(errors), np.cos(errors)
    smooth = train.projection_actions(frames, ramp_rad=0.5)[:, 0]
    np.testing.assert_allclose(smooth, [4 / 21, -10 / 21, 1.0, 0.5, 0.1, -0.1], atol=1e-5)
    np.testing.assert_allclose(train.projection_actions(frames)[3:, 0], [1.0, 1.0, -1.0], atol=1e-6)  # it jumps


def test_imitation_weight_falls_linearly_to_its_end_fraction():
    config = train.TrainConfig(imitation_coef=2.0, imitation_end=0.2)
    # 11 iterations: 2.0 at the first, 2.0 * 0.2 = 0.4 at the last, 2.0 * (1 - 0.8 * 0.5) = 1.2 half way
    assert [round(train.imitation_weight(config, k, 11), 9) for k in (0, 5, 10)] == [2.0, 1.2, 0.4]
    assert train.imitation_weight(train.TrainConfig(imitation_coef=1.5), 7, 11) == 1.5      # default end: constant
    assert train.imitation_weight(config, 0, 1) == 2.0                                        # one iteration


@pytest.mark.parametrize("field, value", [("imitation_end", 1.5), ("gamma", float("nan")), ("num_workers", 9),
                                          ("teacher_ramp_rad", -0.1), ("total_steps", 0)])
def test_bad_config_values_name_the_field_and_its_range(field, value):
    with pytest.raises(ValueError, match=rf"TrainConfig\.{field} = .* outside the allowed range \["):
        train.TrainConfig(num_envs=8, **{field: value})


def test_rough_robots_get_the_rough_imitation_factor():
    config = train.TrainConfig(imitation_rough=0.2)
    weights = train.robot_imitation_weights(config, ["rough", "flat", "rough", "flat"])
    assert weights.tolist() == pytest.approx([0.2, 1.0, 0.2, 1.0])
    # the training batch is flattened from (T, N) as row t * N + robot, so np.tile(weights, T) follows the robots
    assert np.tile(weights, 3).reshape(3, 4)[:, 0].tolist() == pytest.approx([0.2] * 3)
