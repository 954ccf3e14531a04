import configs  # noqa: F401  first: it pins the CPU kernels before numpy and torch load
import numpy as np
import pytest
import torch

import recipe
import agent
import robot
import rock
import train
from test_train import tiny


def test_behaviour_clone_fits_the_projection_controller():
    env = rock.RockEnv(coast_steps=0)
    obs, _ = env.reset(seed=2)
    controller = robot.ProjectionController()
    rows, labels = [], []
    for _ in range(400):
        action = controller(obs)
        rows.append(obs)
        labels.append(action)
        obs, *_ = env.step(action)
    env.close()
    torch.manual_seed(0)
    model = agent.ActorCritic()
    obs_array, actions = np.array(rows, np.float32), np.array(labels, np.float32)
    with torch.no_grad():
        before = float(
            (
                (model.actor(torch.as_tensor(obs_array)).clamp(-1, 1) - torch.as_tensor(actions))
                ** 2
            ).mean()
        )
    after = recipe.behaviour_clone(model, obs_array, actions, epochs=40)
    assert after < 0.1 * before and after < 0.02


def test_critic_warmup_leaves_the_actor_as_it_was(tmp_path):
    torch.manual_seed(0)
    initial = agent.ActorCritic(init_std=0.5)        # the seed-0 network train() builds first
    config = tiny(tmp_path, total_steps=64, init_std=0.5)
    result = train.train(
        config, recipe.Recipe(recipe.RecipeConfig(critic_warmup_iterations=1), config)
    )
    state = torch.load(result["checkpoint"], weights_only=True)["model"]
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
    # fresh, so kd plays no part
    expected = np.array([robot.ProjectionController()(o) for o in batch])
    np.testing.assert_allclose(recipe.teacher_actions(batch), expected, atol=1e-6)
    assert 0.05 < np.mean(np.abs(expected) == 1.0) < 0.95  # both saturated and linear cases
    # The smooth teacher, by hand for motor angle 0 and projection angle e: kp e / 21 clipped, and
    # within 0.5 rad
    # of e = +-pi at most (pi - |e|) / 0.5 in size.
    col = robot.OBS_INDEX
    errors = np.array([0.2, -0.5, 2.0, np.pi - 0.25, np.pi - 0.05, -np.pi + 0.05])
    frames = np.zeros((len(errors), robot.OBS_SIZE), np.float32)
    frames[:, col["cos_motor_angle"]] = 1.0
    frames[:, col["sin_projection_angle"]], frames[:, col["cos_projection_angle"]] = np.sin(
        errors
    ), np.cos(errors)
    smooth = recipe.teacher_actions(frames, ramp_rad=0.5)[:, 0]
    np.testing.assert_allclose(smooth, [4 / 21, -10 / 21, 1.0, 0.5, 0.1, -0.1], atol=1e-5)
    # it jumps
    np.testing.assert_allclose(
        recipe.teacher_actions(frames)[3:, 0], [1.0, 1.0, -1.0], atol=1e-6
    )


def test_imitation_weight_falls_linearly_to_its_end_fraction():
    config = recipe.RecipeConfig(imitation_coef=2.0, imitation_end=0.2)
    # 11 iterations: 2.0 at the first, 2.0 * 0.2 = 0.4 at the last, 2.0 * (1 - 0.8 * 0.5) = 1.2
    # half way
    assert [round(recipe.imitation_weight(config, k, 11), 9) for k in (0, 5, 10)] == [2.0, 1.2, 0.4]
    # default end: constant
    assert recipe.imitation_weight(recipe.RecipeConfig(imitation_coef=1.5), 7, 11) == 1.5
    assert recipe.imitation_weight(config, 0, 1) == 2.0  # one iteration


def test_the_stick_weights_the_imitation_from_the_commands_length():
    obs = np.zeros((4, robot.OBS_SIZE), np.float32)
    cx, cy = robot.OBS_INDEX["command_x"], robot.OBS_INDEX["command_y"]
    obs[:, [cx, cy]] = [[0.5, 0.0], [0.0, -0.75], [0.6, 0.8], [0.3, 0.4]]   # lengths .5 .75 1 .5
    # gait 0, 0.5, 1, 0: weight 1 - (1 - 0.2) x gait = 1, 0.6, 0.2, 1
    assert np.allclose(recipe.stick_weights(obs, 0.2), [1.0, 0.6, 0.2, 1.0])
    assert np.allclose(recipe.stick_weights(obs, 0.0), [1.0, 0.5, 0.0, 1.0])
    assert np.all(recipe.stick_weights(obs, 1.0) == 1.0)       # the default: the same everywhere


def test_at_full_stick_with_imitation_full_stick_0_the_loss_is_ppos_alone():
    torch.manual_seed(0)
    obs = torch.zeros(8, robot.OBS_SIZE)
    obs[:, robot.OBS_INDEX["command_x"]] = 1.0                             # full stick, along x
    obs[:, robot.OBS_INDEX["sin_projection_angle"]] = 1.0                  # theta = pi/2, q = 0:
    obs[:, robot.OBS_INDEX["cos_motor_angle"]] = 1.0                       # the teacher says +1
    batch, mean, ppo = {"obs": obs}, torch.zeros(8, 1), torch.tensor(0.25)
    loss = {}
    for full_stick in (0.0, 1.0):
        config = recipe.RecipeConfig(imitation_coef=2.0, imitation_full_stick=full_stick)
        extension = recipe.Recipe(config, train.TrainConfig(total_steps=1000))
        loss[full_stick], _ = extension.minibatch_loss(ppo, mean, None, batch, 0, 10)
    assert float(loss[0.0]) == 0.25                                       # PPO's loss, untouched
    assert float(loss[1.0]) == pytest.approx(0.25 + 2.0 * 1.0)            # + 2 x (0 - 1)^2


def test_the_stall_gate_drops_the_teacher_only_where_the_shell_rests_and_it_asks_for_little():
    obs = np.zeros((4, robot.OBS_SIZE), np.float32)
    gyro = robot.OBS_INDEX["gyro_w_rad_s"]
    obs[:, gyro] = np.array([0.0, 0.5, 3.0, 0.0]) * robot.OBS_SCALES[gyro]  # rad/s, scaled
    teacher = np.array([0.03, 0.0, 0.0, -1.0])        # at rest / slow / rolling / from rest
    # max(|w| / 1 rad/s, |a| / 0.5): 0.06, 0.5, 1 (clipped), 1 (clipped)
    assert np.allclose(recipe.stall_gates(obs, teacher, 1.0), [0.06, 0.5, 1.0, 1.0])
    assert np.all(recipe.stall_gates(obs, teacher, 0.0) == 1.0)       # the default: off
    with pytest.raises(ValueError, match="stall_gate_rad_s"):
        recipe.RecipeConfig(stall_gate_rad_s=-1.0)
    with pytest.raises(ValueError, match="stall_kick=1.0 needs stall_gate_rad_s"):
        recipe.RecipeConfig(stall_kick=1.0)                         # a kick nowhere
    with pytest.raises(ValueError, match="stall_weight=10.0 needs stall_kick"):
        recipe.RecipeConfig(stall_gate_rad_s=1.0, stall_weight=10.0)  # a weight on nothing


def test_the_stall_gate_and_kick_spare_the_fast_gaits_copy_at_full_stick():
    obs = torch.zeros(2, robot.OBS_SIZE)
    obs[0, robot.OBS_INDEX["command_x"]] = 0.5                             # precise stick
    obs[1, robot.OBS_INDEX["command_x"]] = 1.0                             # full stick
    obs[:, robot.OBS_INDEX["cos_projection_angle"]] = 1.0                  # theta = 0 = q: the
    obs[:, robot.OBS_INDEX["cos_motor_angle"]] = 1.0                       # teacher asks for 0
    model = agent.ActorCritic(hidden=(8,))
    config = recipe.RecipeConfig(imitation_coef=1.0, keep_fast_gait=True, stall_gate_rad_s=1.0)
    extension = recipe.Recipe(config, train.TrainConfig(total_steps=1000))
    extension.model = model
    with torch.no_grad():
        fast = model.mean(obs).clamp(-1, 1)
    mean = torch.full((2, 1), 0.5)                        # the actor, 0.5 from the teacher's 0
    loss, _ = extension.minibatch_loss(torch.tensor(0.0), mean, None, {"obs": obs}, 0, 10)
    # the resting precise sample is gated (0.0 x ...); the full-stick one still targets the copy
    assert float(loss) == pytest.approx(float((0.5 - fast[1, 0]) ** 2) / 2, rel=1e-5)
    kicking = recipe.Recipe(recipe.RecipeConfig(imitation_coef=1.0, keep_fast_gait=True,
                                                stall_gate_rad_s=1.0, stall_kick=1.0),
                            train.TrainConfig(total_steps=1000))
    kicking.model = model
    loss, _ = kicking.minibatch_loss(torch.tensor(0.0), mean, None, {"obs": obs}, 0, 10)
    # the resting precise sample (gate 0: at rest, the teacher asks for 0) now targets the kick
    assert float(loss) == pytest.approx(((0.5 - 1.0) ** 2 + float((0.5 - fast[1, 0]) ** 2)) / 2,
                                        rel=1e-5)
    heavier = recipe.Recipe(recipe.RecipeConfig(imitation_coef=1.0, keep_fast_gait=True,
                                                stall_gate_rad_s=1.0, stall_kick=1.0,
                                                stall_weight=10.0),
                            train.TrainConfig(total_steps=1000))
    heavier.model = model
    loss, _ = heavier.minibatch_loss(torch.tensor(0.0), mean, None, {"obs": obs}, 0, 10)
    # the stalled sample counts 10 times; the full-stick one is not stalled's (gait 1): once
    assert float(loss) == pytest.approx((10 * (0.5 - 1.0) ** 2
                                         + float((0.5 - fast[1, 0]) ** 2)) / 2, rel=1e-5)


def test_the_imitation_begins_at_imitation_start():
    config = recipe.RecipeConfig(imitation_coef=2.0, imitation_start=0.5)
    # 11 iterations: progress 0, 0.4 before the start; 0.5, 1.0 from it on (imitation_end 1)
    assert [recipe.imitation_weight(config, k, 11) for k in (0, 4, 5, 10)] == [0, 0, 2.0, 2.0]


def test_keep_fast_gait_targets_the_frozen_actor_at_full_stick_the_controller_at_precise():
    torch.manual_seed(0)
    model = agent.ActorCritic(hidden=(8,))
    obs = torch.zeros(3, robot.OBS_SIZE)
    obs[:, robot.OBS_INDEX["sin_projection_angle"]] = 1.0                  # theta = pi/2, q = 0:
    obs[:, robot.OBS_INDEX["cos_motor_angle"]] = 1.0                       # the teacher says +1
    obs[:, robot.OBS_INDEX["command_x"]] = torch.tensor([1.0, 0.5, 0.75])  # gait 1, 0, 0.5
    config = recipe.RecipeConfig(imitation_coef=1.0, keep_fast_gait=True)
    extension = recipe.Recipe(config, train.TrainConfig(total_steps=1000))
    extension.warm_start(model, None, None, train.TrainConfig(total_steps=1000))
    fast = model.mean(obs).clamp(-1, 1).detach()                          # the copy's actions
    targets = torch.stack([fast[0, 0], torch.tensor(1.0), 0.5 * (1.0 + fast[2, 0])])
    loss = {}
    for k in range(3):
        mean = torch.zeros(1, 1)
        loss[k], _ = extension.minibatch_loss(torch.tensor(0.0), mean, None,
                                              {"obs": obs[k:k + 1]}, 0, 10)
        assert float(loss[k]) == pytest.approx(float(targets[k]) ** 2, rel=1e-5), k
        with torch.no_grad():                     # the live actor moves; the copy must not
            model.actor[0].bias += 1.0
    assert torch.equal(extension.fast.mean(obs).clamp(-1, 1), fast)


@pytest.mark.parametrize("field, value", [("imitation_end", 1.5), ("teacher_ramp_rad", -0.1),
                                          ("warm_start_steps", -1), ("imitation_full_stick", 2),
                                          ("imitation_start", 0.95)])
def test_bad_recipe_values_name_the_field_and_its_range(field, value):
    with pytest.raises(
        ValueError, match=rf"RecipeConfig\.{field} = .* outside the allowed range \["
    ):
        recipe.RecipeConfig(**{field: value})


@pytest.mark.slow
def test_the_recipe_resumes_with_its_own_settings_and_refuses_others(tmp_path):
    config = tiny(tmp_path, total_steps=64)
    settings = recipe.RecipeConfig(imitation_coef=1.0, warm_start_steps=16)
    first = train.train(config, recipe.Recipe(settings, config))
    assert torch.load(first["checkpoint"], weights_only=True)["extension"]["imitation_coef"] == 1.0
    longer = train.resume_config(first["checkpoint"], total_steps=128)
    with pytest.raises(ValueError, match="other settings"):
        train.train(longer)                                   # plain PPO on a recipe's checkpoint
    resumed = train.train(longer, recipe.Recipe(settings, longer))
    assert resumed["steps"] >= 128


def test_a_warm_start_longer_than_the_run_is_refused():
    config = train.TrainConfig(total_steps=1000, num_envs=4, steps_per_env=16)
    with pytest.raises(ValueError, match="warm_start_steps = 5000 leaves no PPO iteration"):
        recipe.Recipe(recipe.RecipeConfig(warm_start_steps=5000), config)
