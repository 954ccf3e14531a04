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
# # 4. Speed against precision, and how many episodes a claim needs
#
# `docs/RESULTS.md` trains many policies, each 600 k steps or more, and scores each on two things:
# its speed along the command on rough ground with domain randomisation (v.d, m/s, over held-out
# episodes) and its cross-track error round the rectangle on flat ground (m, tape operator, seeds
# 0-4). The target was a policy 1.5 times the projection controller's speed with 0.8 times its
# cross-track error. No policy reached it. This notebook plots the measured table (no training
# here: the numbers are the ones `docs/RESULTS.md` printed, each with its command there) and then
# measures, live and small, why a difference between two controllers needs hundreds of episodes.
# About a minute. Make it with `jupytext --to ipynb examples/notebooks/04_speed_and_precision.py`.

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
import matplotlib.pyplot as plt
import numpy as np

import agent
import robot
import rock
from examples import compare, rectangle

# %% [markdown]
# ## The measured trade-off
#
# Rows of `docs/RESULTS.md`, section Training: "Levers tried for one policy that wins on both"
# (training seed 0 and 600 k steps unless named, 100 paired held-out episodes from seed 200001; the
# controller there: 0.176 m/s, 0.210 m), the gated imitation's two more seeds, and the plain-PPO
# seed study (training seeds 0-4, 400 episodes each), all trained by PPO as it was before "PPO's
# fixes" (some of their options have since been removed: RESULTS names the code that trains them);
# beside them plain PPO after the fixes, with the robots coasting at random phases (the seed study
# "Coasting at random phases": seeds 0-4, 400 episodes each) and the policy shipped until commit
# 820bef1 (imitation 6, before stall recovery; `git checkout 820bef1`) at both ends of its stick,
# from "Held-out comparison" (full stick: 400 episodes; the precise stick: 100; the tape on
# rectangle seeds 0-19). The drift=-200 run, which learnt to stand still (0.006 m/s, no lap), is
# left out.

# %%
controller = (0.176, 0.210)
levers = {                                    # name: (v.d m/s, tape cross-track RMS m)
    "imitation 0.3": (0.246, 0.398), "imitation 1.0": (0.163, 0.229),
    "waypoint commands": (0.200, 0.476), "tape commands": (0.128, 0.522),
    "imitation 0.3, drift -100": (0.159, 0.287), "gated imitation 4 rad/s": (0.193, 0.235),
    "gated, 1 M steps": (0.183, 0.261), "gated, 2 M steps": (0.159, 0.251),
    "gated, seed 1": (0.174, 0.219), "gated, seed 2": (0.164, 0.235),
    "gated 8 rad/s": (0.194, 0.254),
    "recipe shipped before the stick, rough and tape": (0.147, 0.266),
    "gated, rough x2": (0.177, 0.294), "privileged critic": (0.225, 0.679),
    "gated, privileged critic": (0.164, 0.239), "no forced coasting": (0.226, 0.656),
    "no coasting, heading -30": (0.138, 0.624), "tape only, flat": (0.168, 0.329),
    "tape only, seed 1": (0.162, 0.227), "tape only, 2 M": (0.156, 0.313),
    "tape only, cross-track -300": (0.146, 0.460), "tape only, no DR": (0.181, 0.287),
}
plain_ppo_seeds = [(0.261, 0.463), (0.173, 1.82), (0.195, 0.51), (0.206, 0.604), (0.246, 22.2)]
plain_ppo_fixed = [(0.334, 0.478), (0.271, 0.997), (0.315, 0.439), (0.336, 1.04), (0.317, 0.461)]
labelled = {"imitation 0.3": (4, 3), "imitation 1.0": (-20, 8), "gated imitation 4 rad/s": (4, 3),
            "privileged critic": (-30, 8), "no forced coasting": (4, -10),
            "tape commands": (4, 3), "tape only, flat": (4, 3)}         # label offsets, points
fig, ax = plt.subplots(figsize=(11, 5.5))
ax.add_patch(plt.Rectangle((1.5 * controller[0], 0.1), 0.1, 0.8 * controller[1] - 0.1,
                           color="tab:green", alpha=0.2, label="the target: 1.5 x faster, 0.8 x "
                           "the cross-track"))
speeds, errors = np.array(list(levers.values())).T
ax.scatter(speeds, errors, color="tab:blue",
           label="a lever, one training seed (PPO before its fixes)")
for name, offset in labelled.items():
    ax.annotate(name, levers[name], fontsize=7, xytext=offset, textcoords="offset points")
ppo = np.array(plain_ppo_seeds)
ax.scatter(ppo[:, 0], np.minimum(ppo[:, 1], 2.9), marker="s", color="tab:orange",
           label="plain PPO before its fixes, training seeds 0-4 (seed 4 at 22 m, at the top)")
fixed = np.array(plain_ppo_fixed)
ax.scatter(fixed[:, 0], fixed[:, 1], marker="s", color="tab:purple",
           label="plain PPO now (random coasting phases), training seeds 0-4")
ax.scatter(*controller, marker="*", s=250, color="black", label="projection controller")
shipped = np.array([(0.156, 0.220), (0.280, 1.309)])          # precise stick, full stick
ax.plot(*shipped.T, "D-", color="tab:red",
        label="the policy shipped until 820bef1: precise stick (left), full")
ax.set_yscale("log")
ax.set_xlim(0.1, 0.36)
ax.set_ylim(0.1, 3.0)
ax.set_xlabel("v.d on rough ground with DR (m/s): faster to the right")
ax.set_ylabel("cross-track RMS round the rectangle (m): more precise lower")
ax.set_title("docs/RESULTS.md: each policy's speed and precision")
ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
plt.show()

# %% [markdown]
# Reading the figure: the imitation weight moves a policy along one line, from plain PPO's speed
# (and wandering) to the teacher's precision (and speed); nothing trained here sits in the green
# box, and plain PPO's five training seeds spread over most of the speed axis. A row of one
# training seed is one sample of that spread.

# %% [markdown]
# ## Why hundreds of episodes
#
# A paired comparison runs two controllers on the same episodes and takes the mean and standard
# error of their per-episode differences. The standard error falls as `1 / sqrt(n)`: to resolve a
# difference `D` at two standard errors takes about `n = (2 s / D)^2` episodes, `s` the spread of
# one episode's difference. Below, eight held-out episodes of the shipped policy against the
# controller on rough ground.

# %%
policy = agent.load_policy()                 # the shipped policy: nothing trains here
results = {name: compare.evaluate_tracking(controller, episodes=8, seed=200_001)
           for name, controller in (("projection", robot.ProjectionController()),
                                    ("policy", policy))}
differences = (np.array(results["policy"]["per_episode_velocity_along_m_s"])
               - np.array(results["projection"]["per_episode_velocity_along_m_s"]))
spread = differences.std(ddof=1)
mean, error = compare.paired_difference(results, "policy")["velocity_along_m_s"]
print(f"paired v.d over 8 episodes: {mean:+.3f} +- {error:.3f} m/s; one episode's spread "
      f"{spread:.3f} m/s")
for resolve in (0.05, 0.02, 0.01):
    print(f"to resolve {resolve:.2f} m/s at two standard errors: about "
          f"{int(np.ceil((2 * spread / resolve) ** 2))} episodes")
fig, ax = plt.subplots(figsize=(6, 3))
ax.bar(np.arange(8), differences)
ax.axhline(mean, color="black", lw=1, label=f"mean {mean:+.3f} m/s")
ax.axhspan(mean - error, mean + error, color="grey", alpha=0.3, label="+- one standard error")
ax.set_xlabel("episode (seed 200001 + k)")
ax.set_ylabel("policy - controller v.d (m/s)")
ax.legend(fontsize=8)
plt.show()

# %% [markdown]
# ## Precision, live: two rectangle laps each
#
# Cross-track error round the rectangle on seeds 0 and 1 (the robot's start roll and pendulum
# angle differ), each lap given 60 s, the stick at the precise gait (`rectangle.run`'s default on
# flat ground). Over seeds 0-39 with stall recovery, `docs/RESULTS.md` ("Stall recovery") has the
# controller at 0.206 m with the tape operator and the shipped policy at 0.214 m, both 40 of 40
# laps: at the precise stick near the controller's course. Two laps are two
# samples, and a single lap's time and error can differ from machine to machine, as the chaotic
# closed loop amplifies the last bits of the arithmetic.

# %%
for name in ("projection", "policy"):
    laps = [rectangle.run(name, seed=seed, plot=False, time_limit_s=60) for seed in (0, 1)]
    print(f"{name:>10}: " + ", ".join(
        f"seed {seed}: {'done' if lap['completed'] else 'not done'} in {lap['time_s']:.1f} s, "
        f"cross-track {lap['cross_track_rms_m']:.3f} m" for seed, lap in zip((0, 1), laps)))
