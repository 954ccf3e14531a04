# ---
# jupyter:
#   jupytext:
#     text_representation:
#       extension: .py
#       format_name: percent
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # 2. PPO: advantages, the clipped loss, a tiny run, and the shipped policy
#
# `train.py` is proximal policy optimisation (PPO) in plain PyTorch. This notebook computes its
# two pure functions by hand (`compute_gae`, `ppo_loss`), runs a training run of a few seconds to
# show the loop and its log, then shows how the shipped policy was trained (its command and its
# log's learning curve, without rerunning it), loads it and looks at what its value function
# predicts. About a minute in all.
#
# Make it with `jupytext --to ipynb examples/notebooks/02_ppo.py`; files go under `runs/`.

# %% [markdown]
# ## Setup
#
# The first cell, as in notebook 1 (whose "Setup" says more): if Python does not find the library,
# pip installs it, editable, from `ROCK_REPO`: a folder or a `git+https://` URL; left at `None`,
# the environment variable `ROCK_REPO`, else `../..`, the repository this notebook sits in. On
# Colab (torch is preinstalled there) set it to the uploaded folder or to the URL. Then
# `import cpu; cpu.pin()` pins numpy's and torch's CPU kernels before they load.

# %%
ROCK_REPO = None  # where pip installs the library from if it is missing: a folder or git+https://
import importlib.util
import os
import subprocess
import sys

if importlib.util.find_spec("agent") is None:              # not installed: install it, editable
    source = ROCK_REPO or os.environ.get("ROCK_REPO") or os.path.join("..", "..")
    if source.startswith("git+"):                             # a URL: clone it, then as a folder
        if not os.path.isdir("rock"):
            subprocess.check_call(["git", "clone", "--depth", "1", source[len("git+"):], "rock"])
        source = "rock"
    subprocess.check_call([sys.executable, "-m", "pip", "install", "-e", source])
    sys.path.insert(0, os.path.abspath(source))               # importable now, without a restart

import cpu; cpu.pin()  # noqa: E702  first: the CPU kernels, before numpy and torch load
import math

import matplotlib.pyplot as plt
import numpy as np
import torch

import agent
import robot
import rock
import train
from examples import learning_curve

# %% [markdown]
# ## Generalised advantage estimation (GAE), by hand
#
# One robot, three steps, every reward 1, every value estimate 0.5, `gamma` 0.9 and `lambda` 0.5.
# With `delta_t = r_t + gamma V(s_{t+1}) - V(s_t)` and `A_t = delta_t + gamma lambda A_{t+1}`:
#
# - the episode **terminates** after step 2 (the robot fell): no value after it, so
#   `delta_2 = 1 - 0.5 = 0.5`, `A_2 = 0.5`; `delta_1 = 1 + 0.45 - 0.5 = 0.95`,
#   `A_1 = 0.95 + 0.45 * 0.5 = 1.175`; `A_0 = 0.95 + 0.45 * 1.175 = 1.479`.
# - the episode is **truncated** after step 2 (the time limit, not a failure): the robot would
#   have gone on, so the value of the cut-off state is bootstrapped: `delta_2 = 1 + 0.45 - 0.5 =
#   0.95`, and every advantage is larger.
#
# Folding the two into one `done` (as many implementations do) would teach the robot that the time
# limit is a cliff.

# %%
rewards = np.ones((3, 1))
values = np.full((3, 1), 0.5)
next_values = np.full((3, 1), 0.5)
end = np.array([[0.0], [0.0], [1.0]])
for name, terminated, truncated in (("terminated", end, 0 * end), ("truncated", 0 * end, end)):
    advantages, returns = train.compute_gae(rewards, values, next_values, terminated, truncated,
                                            gamma=0.9, lam=0.5)
    print(f"{name:>10}: advantages {advantages[:, 0].round(3)}, returns {returns[:, 0].round(3)}")

# %% [markdown]
# ## The clipped surrogate: why PPO clips
#
# PPO improves the policy on data the previous policy collected. The ratio `r` of the new to the old
# probability of an action weighs its advantage `A`; the loss is `-min(r A, clip(r, 1 - 0.2,
# 1 + 0.2) A)`. Once an action with `A > 0` is 20 % more likely than before, pushing it further
# gains nothing (the gradient is zero), and likewise for `A < 0` below 0.8: one batch cannot move
# the policy far. Below, `train.ppo_loss` itself, for one action whose log-probability is shifted
# to give each ratio (value and entropy terms switched off).

# %%
ratios = np.linspace(0.5, 1.5, 101)
fig, ax = plt.subplots(figsize=(6, 3.2))
for advantage in (1.0, -1.0):
    losses = []
    for ratio in ratios:
        mean, log_std, action = torch.zeros(1, 1), torch.zeros(1), torch.zeros(1, 1)
        old_log_prob = train.gaussian_log_prob(action, mean, log_std) - math.log(ratio)
        loss, _ = train.ppo_loss(mean, log_std, torch.zeros(1), action, old_log_prob,
                                 torch.tensor([advantage]), torch.zeros(1), torch.ones(1),
                                 clip=0.2, value_coef=0.0, entropy_coef=0.0)
        losses.append(-loss.item())
    # the objective stops growing at ratio 1 + clip for A > 0, and at 1 - clip for A < 0
    assert abs(max(losses) - (1.2 if advantage > 0 else -0.8)) < 1e-6, (advantage, max(losses))
    ax.plot(ratios, losses, label=f"A = {advantage:+.0f}")
ax.axvspan(0.8, 1.2, color="grey", alpha=0.15, label="clip range 0.8 .. 1.2")
ax.set_xlabel("ratio new / old probability of the action")
ax.set_ylabel("objective (minus the loss)")
ax.legend(fontsize=8)
plt.show()

# %% [markdown]
# ## A tiny training run
#
# `train.train(TrainConfig(...))` is the whole loop: collect a rollout from every robot, compute
# advantages, update the network for a few epochs, print one line. Four robots, 64 steps each,
# three iterations: a few seconds, far too short to learn anything, enough to read the log. The
# progress line's columns are explained when it starts. A real run is `python train.py`: 1.05 M
# steps, 7.6-8.9 minutes measured on two cores, and on six training seeds 1.5-2.0 times the
# controller's speed on rough ground (README, "A few lines to try").

# %%
config = train.TrainConfig(total_steps=3 * 4 * 64, num_envs=4, num_workers=1, steps_per_env=64,
                           run_dir="runs/notebook_ppo")
result = train.train(config)
log = learning_curve.read_log(result["log"])
print({key: log[key] for key in ("steps", "velocity_along_m_s", "policy_loss", "value_loss")})

# %% [markdown]
# ## How the shipped policy was trained: its command and its learning curve
#
# The shipped policy is the same loop as the tiny run above, `train.train`, with 32 robots and
# the stick's recipe, run by this command (README, "A few lines to try"):
#
#     python recipe.py --gaits --keep-fast-gait --imitation-coef 12 --imitation-full-stick 0.5 \
#       --imitation-start 0.4 --teacher-ramp-rad 0.25 --total-steps 2600000 --seed 0 \
#       --run-dir runs/ship
#     python -c "import agent; agent.ship('runs/ship/checkpoint.pt')"
#
# `recipe.py` is plain PPO for the first 40 % of the iterations (`--imitation-start 0.4`), then
# adds an imitation term whose teacher is the projection controller at the precise stick and the
# network's own earlier copy at full stick. Rerunning it takes as long as its log's elapsed time
# (printed below); the log ships with the policy, `policies/rock_policy_log.csv`, one row per
# iteration with the columns of the tiny run's log, so the training can be read without being
# rerun. The spike of the KL where the imitation starts is the imitation's first update. The
# dashed line is the projection controller's velocity along the command on rough ground
# (0.16-0.18 m/s in `docs/RESULTS.md`, 0.171 on its 400 held-out episodes); the training
# rollouts mix flat and rough ground and the exploration noise, so the line is a landmark, not a
# score.

# %%
shipped_log = learning_curve.read_log(f"{agent.HERE}/policies/rock_policy_log.csv")
iterations = len(shipped_log["steps"])
imitation_from = shipped_log["steps"][int(math.ceil(0.4 * (iterations - 1)))]
print(f"the shipped run's log: {iterations} iterations, {shipped_log['steps'][-1]:.0f} steps in "
      f"{shipped_log['elapsed_s'][-1] / 60:.1f} minutes; imitation from {imitation_from:.0f} "
      f"steps; explained variance over the last 20 iterations "
      f"{np.mean(shipped_log['explained_variance'][-20:]):.2f}")
curve = learning_curve.run(f"{agent.HERE}/policies/rock_policy_log.csv", baseline_m_s=0.171)
plt.show()
policy = agent.load_policy()                     # the policy that run made, as shipped

# %% [markdown]
# ## What the value function does
#
# The critic `V(s)` predicts the discounted return from a state, `sum_k gamma^k r_{t+k}`
# (`gamma` 0.995: a horizon of about 200 steps, 2.4 s), under the reward the policy was trained
# with (the authors' reward, as the shipped run's checkpoint stores it). GAE uses it to tell a
# lucky episode from a good action. Below, one 20 s episode of the shipped policy in each of three
# settings: the critic's prediction beside the return the episode actually paid (over the first
# 10 s, where the return is not cut short by the episode's end). The critic sees only the
# observation, not the terrain, the friction or the motor gain that domain randomisation drew, so
# it can only predict what such states earn over the draws it was trained on: here far below the
# nominal robot's return on flat ground, much nearer the randomised draws'. `V` is also an
# expectation over what may come (a new random command every 3-5 s, `robot.TaskConfig`'s
# `command_period_s`), so one episode's return scatters round it; the printed correlations say
# how much of an episode's course the critic foresees. The learning curve's explained variance
# (printed above) is measured against GAE's returns, which lean on `V` itself after a few steps
# (`lambda` 0.9, `train.TrainConfig`'s `gae_lambda`), not against a whole episode's return.

# %%
gamma = 0.995
settings = agent.load_checkpoint(agent.SHIPPED_POLICY)["config"]        # the run's TrainConfig
weights = train.reward_weights(settings["reward"])
fig, axes = plt.subplots(1, 3, figsize=(13, 3.2), sharey=True)
for ax, (terrain, randomize) in zip(axes, (("flat", False), ("flat", True), ("rough", True))):
    env = rock.RockEnv(terrain=terrain, randomize=randomize, coast_steps=0, episode_s=20.0,
                       reward_weights=weights)
    obs, _ = env.reset(seed=200_001)
    observations, rewards = [], []
    truncated = terminated = False
    while not (truncated or terminated):
        observations.append(obs)
        obs, reward, terminated, truncated, _ = env.step(policy(obs))
        rewards.append(reward)
    env.close()
    returns, running = np.zeros(len(rewards)), 0.0
    for t in reversed(range(len(rewards))):
        running = rewards[t] + gamma * running
        returns[t] = running
    with torch.no_grad():
        predicted = policy.model(torch.as_tensor(np.array(observations)))[1].numpy()   # (T,)
    half = len(rewards) // 2
    seconds = np.arange(half) * 0.012
    ax.plot(seconds, returns[:half], label="discounted return paid")
    ax.plot(seconds, predicted[:half], label="critic's prediction V(s)")
    name = f"{terrain}, {'randomised' if randomize else 'nominal robot'}"
    ax.set_title(name, fontsize=9)
    ax.set_xlabel("time (s)")
    correlation = np.corrcoef(returns[:half], predicted[:half])[0, 1]
    print(f"{name:>22}: mean return {returns[:half].mean():+6.1f}, mean V "
          f"{predicted[:half].mean():+6.1f}, correlation {correlation:.2f}")
axes[0].set_ylabel(f"return (reward {settings['reward']})")
axes[0].legend(fontsize=8)
plt.show()
