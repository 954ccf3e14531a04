import csv
import math
import os

import cpu
import numpy as np
import pytest
import torch

import agent
import robot
import rock
import train


def test_gae_by_hand_with_a_timeout_and_a_terminal():
    rewards = np.array([[1.0], [2.0], [3.0]])
    values = np.array([[0.5], [1.0], [1.5]])
    # step 1 cut off (V = 2.0), step 2 terminal (ignored)
    next_values = np.array([[1.0], [2.0], [9.0]])
    terminated = np.array([[0.0], [0.0], [1.0]])
    truncated = np.array([[0.0], [1.0], [0.0]])
    advantages, returns = train.compute_gae(
        rewards, values, next_values, terminated, truncated, 0.9, 0.5
    )
    # t=2: 3 + 0 - 1.5 = 1.5; t=1: 2 + 0.9 x 2.0 - 1.0 = 2.8 (no carry past the cut);
    # t=0: 1 + 0.9 - 0.5 + 0.45 x 2.8
    assert np.allclose(advantages[:, 0], [2.66, 2.8, 1.5])
    assert np.allclose(returns[:, 0], [3.16, 3.8, 3.0])


def test_ppo_loss_by_hand():
    log_prob0, log_prob1 = -0.5 * math.log(2 * math.pi), -0.5 - 0.5 * math.log(2 * math.pi)
    loss, parts = train.ppo_loss(
        mean=torch.zeros(2, 1),
        log_std=torch.zeros(1),
        value=torch.tensor([1.0, 0.0]),
        actions=torch.tensor([[0.0], [1.0]]),
        # ratios 1.5, 0.5
        old_log_prob=torch.tensor([log_prob0 - math.log(1.5), log_prob1 - math.log(0.5)]),
        advantages=torch.tensor([1.0, 1.0]),
        returns=torch.tensor([2.0, 0.1]),
        acted=torch.ones(2),
        clip=0.2,
        value_coef=1.0,
        entropy_coef=0.01,
    )
    assert parts["policy_loss"] == pytest.approx(-(1.2 + 0.5) / 2)  # ratio 1.5 clipped to 1.2
    assert parts["value_loss"] == pytest.approx((1.0 + 0.01) / 2)  # plain squared error, no clip
    assert parts["clip_fraction"] == pytest.approx(1.0)           # both ratios outside [0.8, 1.2]
    assert parts["entropy"] == pytest.approx(0.5 + 0.5 * math.log(2 * math.pi))
    assert loss.item() == pytest.approx(-0.85 + 0.505 - 0.01 * parts["entropy"], abs=1e-6)


def test_a_coasting_sample_credits_nothing_but_the_critic_still_learns_from_it():
    def loss_of(acted, advantage_of_the_second):
        mean = torch.zeros(2, 1, requires_grad=True)
        value = torch.tensor([0.0, 0.0], requires_grad=True)
        loss, parts = train.ppo_loss(mean, torch.zeros(1), value, torch.tensor([[0.5], [-0.5]]),
                                     train.gaussian_log_prob(torch.tensor([[0.5], [-0.5]]),
                                                             torch.zeros(2, 1), torch.zeros(1)),
                                     torch.tensor([2.0, advantage_of_the_second]),
                                     torch.tensor([1.0, 3.0]), torch.tensor(acted), 0.2, 1.0, 0.0)
        loss.backward()
        return parts, mean.grad[:, 0].tolist(), value.grad.tolist()
    parts, mean_grad, value_grad = loss_of([1.0, 0.0], 5.0)
    # at ratio 1 the surrogate's gradient is -A (a - mean) / std^2 / (acted count 1) = -2 x 0.5
    assert parts["policy_loss"] == pytest.approx(-2.0)            # the mean over the acted one
    assert mean_grad == pytest.approx([-1.0, 0.0])                # the coasting sample: no push
    assert value_grad == pytest.approx([-1.0, -3.0])              # 2 (V - R) / 2: both learn
    assert loss_of([1.0, 0.0], -7.0)[0] == parts                  # its advantage does not matter
    both = loss_of([1.0, 1.0], 5.0)
    assert both[0]["policy_loss"] == pytest.approx(-(2.0 + 5.0) / 2)


def test_explained_variance_by_hand():
    returns = np.array([1.0, 2.0, 3.0, 4.0])
    assert train.explained_variance(returns, returns) == 1.0
    assert train.explained_variance(np.full(4, 2.5), returns) == pytest.approx(0.0)
    # residuals 1, -1, 1, -1 (variance 1) against returns' variance 1.25
    assert train.explained_variance(returns + [-1, 1, -1, 1], returns) == pytest.approx(0.2)


def test_every_minibatch_split_covers_each_sample_exactly_once():
    # chunk gives 3 parts of 2 for 6 samples asked into 4 (the PyTorch docs' own example)
    assert len(torch.arange(6).chunk(4)) == 3
    for n, k in ((10, 4), (2048, 4), (4096, 3), (7, 7)):
        parts = torch.randperm(n).tensor_split(k)
        assert len(parts) == k and sorted(torch.cat(parts).tolist()) == list(range(n))


def tiny(tmp_path, **kw):
    return train.TrainConfig(
        **{
            "total_steps": 2 * 4 * 16,
            "num_envs": 4,
            "steps_per_env": 16,
            "num_workers": 2,
            "checkpoint_every": 1,
            "run_dir": str(tmp_path / "run"),
            **kw,
        }
    )


@pytest.mark.slow
def test_tiny_training_checkpoints_loads_and_resumes(tmp_path):
    result = train.train(tiny(tmp_path))
    assert result["iteration"] == 2 and os.path.exists(result["checkpoint"])
    assert not os.path.exists(result["checkpoint"] + ".tmp")
    policy = agent.load_policy(result["checkpoint"])
    action = policy(np.zeros(robot.OBS_SIZE, np.float32))
    assert action.shape == (1,) and -1 <= action[0] <= 1
    with pytest.raises(ValueError, match="shape"):
        policy(np.zeros(44, np.float32))
    resumed = train.train(tiny(tmp_path, total_steps=3 * 4 * 16, resume=result["checkpoint"]))
    assert resumed["iteration"] == 3 and resumed["steps"] == 3 * 64
    rows = list(csv.DictReader(open(tmp_path / "run" / "log.csv")))
    assert [int(r["iteration"]) for r in rows] == [1, 2, 3]


@pytest.mark.slow
def test_same_seed_same_first_iteration_losses(tmp_path):
    a = train.train(tiny(tmp_path / "a", total_steps=64))["first_losses"]
    b = train.train(tiny(tmp_path / "b", total_steps=64))["first_losses"]
    c = train.train(tiny(tmp_path / "c", total_steps=64, seed=1))["first_losses"]
    assert a == b
    assert a != c


def test_wrong_shape_checkpoint_raises(tmp_path):
    result = train.train(tiny(tmp_path, total_steps=64, hidden="32,16"))
    assert agent.load_policy(result["checkpoint"]).model.hidden == (32, 16)  # the shape it stores
    with pytest.raises(ValueError, match="other settings.*'hidden': \\('512,256,128', '32,16'\\)"):
        train.train(tiny(tmp_path, total_steps=128, resume=result["checkpoint"]))
    state = torch.load(result["checkpoint"], weights_only=True)
    state["obs_spec"] = state["obs_spec"][::-1]
    torch.save(state, tmp_path / "other_obs.pt")
    with pytest.raises(
        ValueError, match="observation definition differs.*position 0: .*'last_action'"
    ):
        agent.load_policy(tmp_path / "other_obs.pt")


@pytest.mark.slow
def test_ship_keeps_the_policy_and_drops_the_optimiser(tmp_path):
    result = train.train(tiny(tmp_path, total_steps=64))
    shipped = agent.ship(result["checkpoint"], str(tmp_path / "policy.pt"))
    assert os.path.getsize(shipped) < 0.5 * os.path.getsize(result["checkpoint"])
    full, slim = agent.load_policy(result["checkpoint"]), agent.load_policy(shipped)
    obs = np.random.default_rng(0).uniform(-1, 1, robot.OBS_SIZE).astype(np.float32)
    assert np.array_equal(full(obs), slim(obs))
    assert open(tmp_path / "policy_log.csv").read() == open(result["log"]).read()


def test_reward_override_names_are_checked():
    assert train.reward_weights("misalignment=-20")["misalignment"] == -20.0
    with pytest.raises(ValueError, match="speed"):
        train.TrainConfig(reward="speed=1")


@pytest.mark.parametrize(
    "field, value",
    [
        ("gamma", float("nan")),
        ("num_workers", 9),
        ("total_steps", 0),
        ("checkpoint_every", 0),
        ("max_grad_norm", -1.0),
        ("entropy_coef", float("nan")),
        ("learning_rate", "0.1"),
    ],
)
def test_bad_config_values_name_the_field_and_its_range(field, value):
    with pytest.raises(
        ValueError, match=rf"TrainConfig\.{field} = .* outside the allowed range \["
    ):
        train.TrainConfig(num_envs=8, **{field: value})


@pytest.mark.slow
def test_resume_restores_the_checkpoints_settings_and_keeps_each_log_row_once(tmp_path):
    first = train.train(tiny(tmp_path, total_steps=3 * 64, checkpoint_every=2))
    state = torch.load(first["checkpoint"], weights_only=True)
    state["iteration"], state["steps"] = 2, 128  # as if killed after iteration 3's row
    torch.save(state, first["checkpoint"])
    config = train.config_from_args({"resume": first["checkpoint"], "total_steps": 4 * 64})
    assert config.run_dir == str(tmp_path / "run") and config.checkpoint_every == 2
    with pytest.raises(ValueError, match="num_envs"):
        train.config_from_args({"resume": first["checkpoint"], "num_envs": 8})
    train.train(config)
    rows = list(csv.DictReader(open(tmp_path / "run" / "log.csv")))
    assert [int(r["iteration"]) for r in rows] == [1, 2, 3, 4]


@pytest.mark.parametrize("content", [b"", b"not a checkpoint", b"PK\x03\x04 truncated zip"])
def test_corrupt_checkpoints_name_the_file(tmp_path, content):
    path = tmp_path / "bad.pt"
    path.write_bytes(content)
    with pytest.raises(ValueError, match="bad.pt: not a readable rock checkpoint"):
        agent.load_policy(path)


def test_a_checkpoint_that_runs_code_is_refused(tmp_path):
    class Payload:
        def __reduce__(self):
            return (os.system, ("touch " + str(tmp_path / "ran"),))
    torch.save({"model": Payload()}, tmp_path / "evil.pt")
    with pytest.raises(ValueError, match="evil.pt"):
        agent.load_policy(tmp_path / "evil.pt")
    assert not (tmp_path / "ran").exists()
    torch.save({"weights": torch.zeros(2)}, tmp_path / "state_dict.pt")
    with pytest.raises(ValueError, match=r"state_dict.pt: not a rock checkpoint \(missing"):
        agent.load_policy(tmp_path / "state_dict.pt")


@pytest.mark.parametrize("field, value, message", [
    ("terrains", "flat,bumpy", "bumpy"), ("hidden", "512,,128", "comma-separated integers"),
    ("activation", "gelu", "gelu"), ("reward", "misalignment", "name=number"),
    ("minibatches", 8, "minibatches")])
def test_bad_settings_are_refused_before_any_work(field, value, message):
    with pytest.raises(ValueError, match=message):
        train.TrainConfig(num_envs=2, steps_per_env=4, **{field: value})


def test_help_shows_each_field_docstring():
    docs = train.field_docs(train.TrainConfig)
    assert docs["gae_lambda"].startswith("GAE lambda")
    assert len(docs) == len(train.TrainConfig.__dataclass_fields__)


@pytest.mark.slow
def test_the_command_line_trains_and_resumes(tmp_path):
    import subprocess
    import sys
    script = os.path.join(os.path.dirname(__file__), "..", "train.py")
    run_dir = str(tmp_path / "cli")
    flags = ["--total-steps", "64", "--num-envs", "4", "--steps-per-env", "16",
             "--run-dir", run_dir]
    first = subprocess.run([sys.executable, script, *flags], capture_output=True, text=True,
                           timeout=300)
    assert first.returncode == 0, first.stderr[-2000:]
    again = subprocess.run([sys.executable, script, "--resume", f"{run_dir}/checkpoint.pt",
                            "--total-steps", "128"], capture_output=True, text=True, timeout=300)
    assert again.returncode == 0, again.stderr[-2000:]
    rows = list(csv.DictReader(open(os.path.join(run_dir, "log.csv"))))
    assert [int(r["iteration"]) for r in rows] == [1, 2]
    clash = subprocess.run([sys.executable, script, "--resume", f"{run_dir}/checkpoint.pt",
                            "--num-envs", "8"], capture_output=True, text=True, timeout=300)
    assert clash.returncode != 0 and "num_envs" in clash.stderr


@pytest.mark.slow
def test_sigterm_saves_a_checkpoint_like_ctrl_c(tmp_path):
    import signal
    import subprocess
    import sys
    import time
    script = os.path.join(os.path.dirname(__file__), "..", "train.py")
    run_dir = tmp_path / "term"
    process = subprocess.Popen([sys.executable, script, "--total-steps", "100000",
                                "--num-envs", "4",
                                "--steps-per-env", "16", "--checkpoint-every", "1000",
                                "--run-dir", str(run_dir)], stdout=subprocess.PIPE, text=True)
    for line in process.stdout:                               # wait for the first iteration
        if line.startswith("it "):
            break
    time.sleep(1.0)
    process.send_signal(signal.SIGTERM)
    out, _ = process.communicate(timeout=120)
    assert process.returncode == 128 + signal.SIGTERM and "stopped: checkpoint at iteration" in out
    state = torch.load(run_dir / "checkpoint.pt", weights_only=True)
    rows = list(csv.DictReader(open(run_dir / "log.csv")))
    assert state["iteration"] >= 1 and len(rows) == state["iteration"]


def test_a_run_too_small_for_its_minibatches_says_so():
    with pytest.raises(ValueError, match="cannot fill 4 minibatches"):
        train.TrainConfig(num_envs=1, steps_per_env=1)


@pytest.mark.slow
def test_resuming_a_finished_run_says_so(tmp_path):
    result = train.train(tiny(tmp_path, total_steps=64))
    with pytest.raises(ValueError, match="already trained 64 steps"):
        train.train(train.resume_config(result["checkpoint"]))


def test_the_robots_step_the_same_in_one_process_or_split_over_several():
    """VecRock's split (this process steps the first share, workers the rest) changes no bit."""
    import parallel
    specs = [({"terrain": terrain, "randomize": True}, 10 + i)
             for i, terrain in enumerate(("rough", "flat", "flat"))]
    actions = np.random.default_rng(0).uniform(-1, 1, (20, 3, 1)).astype(np.float32)
    runs = []
    for workers in (1, 3):
        envs = parallel.VecRock(specs, workers)
        try:
            assert len(envs.processes) == workers - 1           # this process steps one share
            first, steps = envs.observations(), [envs.step(a) for a in actions]
        finally:
            envs.close()
        runs.append((first, np.stack([s.obs for s in steps]), np.stack([s.reward for s in steps])))
    for one, split in zip(*runs):
        assert np.array_equal(one, split)


def test_a_dropped_inputs_weights_start_and_stay_at_zero_under_adam():
    keep = agent.input_mask(["history", "sin_projection_angle"]).reshape(3, 15)
    assert keep[1:].sum() == 0 and keep[0].sum() == 14 and keep[0, 13] == 0  # the 14th value
    model = agent.ActorCritic(hidden=(8,), dropped=("cos_motor_angle",))
    optimizer = torch.optim.Adam(model.parameters(), lr=0.1)
    for _ in range(3):
        mean, value = model(torch.randn(16, robot.OBS_SIZE))
        (mean.square().sum() + value.sum()).backward()
        optimizer.step()
        optimizer.zero_grad()
    columns = robot.OBS_INDEX["cos_motor_angle"] + 15 * np.arange(3)
    for first in (model.actor[0], model.critic[0]):
        assert first.weight[:, columns].abs().max() == 0 and first.weight.abs().sum() > 0
    with pytest.raises(ValueError, match="'angle' is not 'history' nor one of.*last_action"):
        train.TrainConfig(drop_inputs="angle")


@pytest.mark.slow
def test_a_dropped_input_stays_unseen_through_training_loading_and_refusal(tmp_path):
    dropped = "history,sin_projection_angle"
    result = train.train(tiny(tmp_path, total_steps=64, num_workers=1, drop_inputs=dropped))
    policy = agent.load_policy(result["checkpoint"])
    keep = agent.input_mask(dropped.split(",")) == 1
    assert keep.sum() == 14 and policy.model.dropped == tuple(dropped.split(","))
    for first in (policy.model.actor[0], policy.model.critic[0]):    # updated, and still 0 there
        assert first.weight[:, ~keep].abs().max() == 0 and first.weight[:, keep].abs().min() > 0
    rng = np.random.default_rng(0)
    obs = rng.uniform(-1, 1, robot.OBS_SIZE).astype(np.float32)
    other = obs.copy()
    other[~keep] = rng.uniform(-1, 1, (~keep).sum())
    assert np.array_equal(policy(obs), policy(other))             # the dropped inputs change nothing
    state = torch.load(result["checkpoint"], weights_only=True)
    state["model"]["actor.0.weight"][:, 20] = 0.1                  # frame t-1 used after all
    torch.save(state, tmp_path / "uses_it.pt")
    with pytest.raises(ValueError, match="use the inputs it records as dropped"):
        agent.load_policy(tmp_path / "uses_it.pt")
