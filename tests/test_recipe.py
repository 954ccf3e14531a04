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


def test_teacher_actions_match_the_projection_controller():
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


def test_the_imitation_once_begun_goes_on_when_the_run_is_extended():
    config = recipe.RecipeConfig(imitation_coef=1.5, imitation_start=0.5)
    # 11 iterations: it begins at iteration 5 (progress 0.5); extended to 21, progress 5 / 20 =
    # 0.25 is before the start, but a begun imitation (started) stays on
    assert recipe.imitation_weight(config, 5, 11) == 1.5
    assert recipe.imitation_weight(config, 5, 21) == 0.0
    assert recipe.imitation_weight(config, 5, 21, started=True) == 1.5
    assert recipe.imitation_weight(recipe.RecipeConfig(imitation_coef=2.0), 0, 1) == 2.0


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
        loss[full_stick] = extension.minibatch_loss(None, ppo, mean, batch, 0, 10)
    assert float(loss[0.0]) == 0.25                                       # PPO's loss, untouched
    assert float(loss[1.0]) == pytest.approx(0.25 + 2.0 * 1.0)            # + 2 x (0 - 1)^2


def test_the_imitation_begins_at_imitation_start():
    config = recipe.RecipeConfig(imitation_coef=2.0, imitation_start=0.5)
    # 11 iterations: progress 0, 0.4 before the start; 0.5, 1.0 from it on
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
    fast = model.mean(obs).clamp(-1, 1).detach()                          # the copy's actions
    targets = torch.stack([fast[0, 0], torch.tensor(1.0), 0.5 * (1.0 + fast[2, 0])])
    loss = {}
    for k in range(3):
        mean = torch.zeros(1, 1)
        loss[k] = extension.minibatch_loss(model, torch.tensor(0.0), mean,
                                           {"obs": obs[k:k + 1]}, 0, 10)
        assert float(loss[k]) == pytest.approx(float(targets[k]) ** 2, rel=1e-5), k
        with torch.no_grad():                     # the live actor moves; the copy must not
            model.actor[0].bias += 1.0
    assert torch.equal(extension.fast.mean(obs).clamp(-1, 1), fast)
    restored = recipe.Recipe(config, train.TrainConfig(total_steps=1000))    # a resume's
    restored.load_state_dict(extension.state_dict(), agent.ActorCritic(hidden=(8,)))
    assert restored.started_at == 0
    assert torch.equal(restored.fast.mean(obs).clamp(-1, 1), fast)


@pytest.mark.parametrize("field, value", [("teacher_ramp_rad", -0.1),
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
    with pytest.raises(ValueError, match="its extension settings are"):
        train.train(longer)                                   # plain PPO on a recipe's checkpoint
    resumed = train.train(longer, recipe.Recipe(settings, longer))
    assert resumed["steps"] >= 128


def test_a_warm_start_longer_than_the_run_is_refused():
    config = train.TrainConfig(total_steps=1000, num_envs=4, steps_per_env=16)
    with pytest.raises(ValueError, match="warm_start_steps = 5000 leaves no PPO iteration"):
        recipe.Recipe(recipe.RecipeConfig(warm_start_steps=5000), config)


SHIPPED_FLAGS = ["--gaits", "--keep-fast-gait", "--imitation-coef", "6", "--imitation-start",
                 "0.4", "--teacher-ramp-rad", "0.25"]
TINY_FLAGS = ["--num-envs", "4", "--steps-per-env", "16", "--num-workers", "1", "--minibatches",
              "2", "--epochs", "2", "--checkpoint-every", "1000"]
LEARNING_STATE = ("model", "optimizer", "extension_state", "torch_rng", "numpy_rng", "lr",
                  "iteration", "steps", "config", "extension", "early_digest")


def same(a, b) -> bool:
    """a and b equal to the bit: tensors, and dicts, lists and numbers of them."""
    if isinstance(a, torch.Tensor):
        return isinstance(b, torch.Tensor) and a.dtype == b.dtype and torch.equal(a, b)
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(same(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)):
        return len(a) == len(b) and all(same(x, y) for x, y in zip(a, b))
    return a == b


@pytest.mark.slow
@pytest.mark.parametrize("sig, at", [("SIGTERM", 3), ("SIGINT", 8)])
def test_a_signal_leaves_an_iterations_end_and_the_run_goes_on(tmp_path, sig, at):
    """The shipped command's flags on a tiny run (16 iterations, the imitation from iteration 6);
    a real signal (SIGINT to the whole process group, as Ctrl-C sends it, workers included) once
    iteration `at` has printed, before the imitation began or after; the checkpoint it leaves
    against an uninterrupted run of the same seed stopped after the same iteration, bit for bit;
    then --resume, extended by 4 iterations, finishes it."""
    import os
    import signal
    import subprocess
    import sys
    total = str(64 * 16)
    argv = SHIPPED_FLAGS + TINY_FLAGS + ["--total-steps", total]
    script = os.path.join(agent.HERE, "recipe.py")
    process = subprocess.Popen([sys.executable, script, *argv, "--run-dir", str(tmp_path / "a")],
                               stdout=subprocess.PIPE, text=True, start_new_session=True)
    for line in process.stdout:
        if line.startswith(f"it {at:4d}/"):
            if sig == "SIGINT":
                os.killpg(process.pid, signal.SIGINT)
            else:
                process.send_signal(signal.SIGTERM)
            break
    out = process.stdout.read()
    assert process.wait(timeout=120) == 128 + getattr(signal, sig) and f"{sig}: stopping" in out
    left = torch.load(tmp_path / "a" / "checkpoint.pt", weights_only=True)
    assert at <= left["iteration"] < 16
    began = left["iteration"] > 6                     # the imitation's first iteration is 6
    assert left["extension_state"]["started_at"] == (6 if began else None)
    config, settings = recipe.parse(argv + ["--run-dir", str(tmp_path / "b")])
    straight = train.train(config, recipe.Recipe(settings, config), stop_after=left["iteration"])
    expected = torch.load(straight["checkpoint"], weights_only=True)
    for state in (left, expected):
        state["config"].pop("run_dir")                # where a run writes is not its state
    for key in LEARNING_STATE:
        assert same(left[key], expected[key]), key
    assert (left["extension_state"]["fast_actor"] is not None) == began
    resumed = subprocess.run([sys.executable, script, "--resume", str(tmp_path / "a" /
                              "checkpoint.pt"), "--total-steps", str(64 * 20)],
                             capture_output=True, text=True, timeout=300)
    assert resumed.returncode == 0, resumed.stderr[-2000:]             # finished: status 0
    final = torch.load(tmp_path / "a" / "checkpoint.pt", weights_only=True)
    assert final["steps"] == 64 * 20 and final["iteration"] == 20          # extended by 4
    log = (tmp_path / "a" / "log.csv").read_text().splitlines()
    assert [int(row.split(",")[0]) for row in log[1:]] == list(range(1, 21))
