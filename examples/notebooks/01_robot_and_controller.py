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
# # 1. The robot and the paper's controller
#
# ROCK (Rolling One-motor Controlled rocK) is the robot of C. Y. Xu, J. Yan, K. Lum and J. K. Yim,
# "Steerable rolling of a 1-DoF robot using an internal pendulum" (University of Illinois at
# Urbana-Champaign). One motor swings a pendulum inside a round but uneven shell: swinging it rolls
# the robot, and because the shell is uneven the motor axis tilts as it rolls, which lets the
# same pendulum steer.
#
# This notebook builds the shell, measures its tilt, computes the paper's projection angle (eq. 1-2)
# by hand, drives the simulated robot with the projection controller, and puts the controller's
# laps round the paper's 2 m x 3 m rectangle beside the shipped learned policy's. Every cell runs
# in seconds (about a minute in all); figures appear under each cell.
#
# Make the notebook from its source in the repository root with
# `jupytext --to ipynb examples/notebooks/01_robot_and_controller.py` (the `notebooks` extra:
# `pip install -e ".[notebooks]"`). Files go under `runs/` beside the notebook.

# %% [markdown]
# ## Setup: the first cell, on a laptop or on Colab
#
# The first code cell uses the library if Python finds it (after the README's `pip install -e`)
# and otherwise installs it with pip from `ROCK_REPO`, the cell's first line. Left at `None`, that
# is the environment variable `ROCK_REPO` if it is set, else `../..`: the repository this notebook
# sits in, as Jupyter runs a notebook in the notebook's own folder. Set it to a folder holding the
# repository, or to a `git+https://` URL of it, which the cell clones into `rock/` first.
#
# - **On Colab**, upload the repository (for instance unzipped to `/content/rock`) and set
#   `ROCK_REPO = "/content/rock"`, or set it to the repository's URL,
#   `ROCK_REPO = "git+https://github.com/OWNER/rock.git"` with its real owner. torch is
#   preinstalled there, so pip keeps it: the README's separate step for torch is not needed.
# - **On a Linux laptop** without the library, install torch's CPU build first (the README's
#   first `pip` line): otherwise pip fetches the default index's CUDA build, several GB.
# - **Editable, and why**: the cell runs `pip install -e`, because a plain `pip install` copies
#   the modules but not `policies/`, the shipped policy loaded below. An editable install is found
#   only by a Python started after it (on Colab: once the runtime is restarted, Runtime > Restart
#   session); the cell also puts the folder on `sys.path`, so this session imports it at once.
# - **The deploy extra** (TensorFlow and `tflite-micro`, for notebook 3's TFLite cells) has Linux
#   x86_64 wheels only; every other cell of the four notebooks runs without it.
#
# The cell's other line to see, `import cpu; cpu.pin()`, runs before numpy and torch load: it
# pins their CPU kernels, so that a recorded lap replays bit for bit (README, "A few lines to
# try"). In a kernel that had loaded numpy or torch before it, it raises (on x86_64 with AVX2)
# and says why: restart the kernel and run this cell first. Where the runtime itself loads numpy
# before any cell (a hosted one may), set `os.environ["ROCK_KERNELS"] = "native"` above it: every
# cell runs the same, and only the bit-for-bit replay of recorded laps is lost.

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
import time

import matplotlib.pyplot as plt
import numpy as np
from IPython.display import Image, display

import agent
import examples
import robot
import rock
import shell
from examples import animation, compare, projection_demo, rectangle, snapshots

# %% [markdown]
# ## The shell, and why it is uneven
#
# Each half of the shell has a bulged side and a dented side (`bulge`, `dent`: fractions of the
# radius), and the two halves are joined turned 180 degrees apart (`offset_deg`). Rolled slowly on
# flat ground, the shell settles at each roll angle where its centre is lowest, and the motor axis
# tilts. `shell.rolling_profile` computes that quasi-static tilt over one turn. A sphere never
# tilts; the default shell (15 %) tilts both ways, which gives the pendulum a lever to steer with.

# %%
fig, ax = plt.subplots(figsize=(7, 3.5))
for unevenness in (0.0, 0.05, 0.15):
    params = shell.ShellParams(bulge=unevenness, dent=unevenness)
    profile = shell.rolling_profile(shell.make_shell(params), n=90)
    tilt = profile["tilt_deg"]
    ax.plot(profile["roll_deg"], tilt, label=f"{unevenness:.0%}: {tilt.min():+.1f} .. "
            f"{tilt.max():+.1f} deg")
    print(f"bulge = dent = {unevenness:.2f}: tilt {tilt.min():+.1f} .. {tilt.max():+.1f} deg")
ax.set_xlabel("roll angle about the motor axis (deg)")
ax.set_ylabel("tilt of the motor axis (deg)")
ax.set_title("quasi-static tilt over one turn")
ax.legend(fontsize=8)
plt.show()

# %% [markdown]
# ## The projection angle (paper eq. 1-2)
#
# The body frame: `w` is the motor axis, `u` and `v` span the plane the pendulum swings in, and the
# pendulum points along `cos(q) u + sin(q) v` at motor angle `q`. To roll toward a direction `d` on
# the ground, the controller puts the pendulum where its ground projection points along `d`:
#
#     theta = atan2(u_x d_y - u_y d_x, v_y d_x - v_x d_y),  plus pi when w_z < 0
#
# Below, a body tilted 30 degrees about the world x axis, commanded toward +x and toward a
# diagonal: the pendulum at `theta`, projected on the ground, points along the command (the cross
# product with `d` is zero and the dot product positive).

# %%
tilt = math.radians(30)
quat = [math.sin(tilt / 2), 0.0, 0.0, math.cos(tilt / 2)]           # x, y, z, w: 30 deg about x
rotation = robot.rotation_matrix(quat)
u, v = rotation[:, 0], rotation[:, 1]
for direction in ([1.0, 0.0], [math.sqrt(0.5), math.sqrt(0.5)]):
    theta = robot.projection_angle(quat, direction)
    pendulum = math.cos(theta) * u + math.sin(theta) * v             # in the world frame
    ground = pendulum[:2] / np.linalg.norm(pendulum[:2])
    cross = ground[0] * direction[1] - ground[1] * direction[0]
    print(f"d = {np.round(direction, 3)}: theta = {math.degrees(theta):+.1f} deg, pendulum's "
          f"ground direction {ground.round(3)}, cross {cross:+.1e}, dot {ground @ direction:.3f}")

# %% [markdown]
# ## The robot in the simulator, one step at a time
#
# `rock.RockEnv` is a Gymnasium environment: `reset` gives the first observation (three frames of
# the paper's Table 1), `step(action)` moves the robot one control period. A controller is any
# function from the observation to an action in [-1, 1], the target motor velocity over
# `robot.ACTION_SCALE_RAD_S`; the cell prints the three sizes. Here the projection controller
# rolls the robot for 250 steps on flat ground toward the environment's random command;
# `reward_terms` are the reward's parts at the last step.

# %%
controller = robot.ProjectionController()
env = rock.RockEnv(terrain="flat", coast_steps=0)     # no forced coasting (training uses it)
obs, info = env.reset(seed=0)
dt = env.params.control_period_s
print(f"observation: {obs.size} numbers; control period {dt * 1000:.0f} ms; action 1 = "
      f"{robot.ACTION_SCALE_RAD_S:.0f} rad/s")
start = info["position"][:2].copy()
for _ in range(250):
    obs, reward, terminated, truncated, info = env.step(controller(obs))
env.close()
moved = info["position"][:2] - start
print(f"command {info['command'].round(2)}; moved {moved.round(2)} m in {250 * dt:.0f} s; "
      f"{np.degrees(math.atan2(moved[1], moved[0])):.0f} deg against the command's "
      f"{np.degrees(math.atan2(info['command'][1], info['command'][0])):.0f} deg")
print({name: round(float(value), 3) for name, value in info["reward_terms"].items()})

# %% [markdown]
# ## Eight commands from rest
#
# `examples/projection_demo.py`: the projection controller from rest toward eight directions, 4 s
# each. A command along the motor axis meets eq. (2)'s singularity: with the axis horizontal every
# pendulum angle projects onto the same line, so the robot must first roll and tilt to turn.

# %%
demo = projection_demo.run(seconds=4.0, directions=8)
plt.show()

# %% [markdown]
# ## Load the shipped policy
#
# The repository ships a policy trained with PPO and the stick's teacher recipe: 2.6 M steps, 27
# minutes on two cores (the README's "A few lines to try" has the command). Notebook 2 runs the
# same training loop for a few seconds, then reads the shipped run's log and plots its learning
# curve over those 2.6 M steps. `agent.load_policy()` loads the result, so no lesson waits on
# training. It is a controller like the projection controller: observation in, action out.

# %%
policy = agent.load_policy()                      # policies/rock_policy.pt
obs, _ = rock.RockEnv(terrain="flat").reset(seed=0)
print("policy:", policy(obs), " projection controller:", robot.ProjectionController()(obs))

# %% [markdown]
# ## The rectangle: the controller beside the policy
#
# The paper's experiment: an operator steers the robot round a 2 m x 3 m rectangle of tape. Here
# the tape-following operator aims `rectangle.LOOKAHEAD_M` (0.4 m) ahead of the robot's nearest
# point on the tape. Time and cross-track error (RMS distance of the path from the tape) are in
# each title; the real robot took 80 s with its learned controller (the paper; README, Results).

# %%
fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
laps = {}
for ax, name in zip(axes, ("projection", "policy")):
    laps[name] = lap = rectangle.run(name, seed=0, plot=False)
    closed = np.vstack([rectangle.CORNERS, rectangle.CORNERS[:1]])
    ax.plot(closed[:, 0], closed[:, 1], color="tab:blue", lw=6, alpha=0.4, label="tape")
    ax.plot(lap["path"][:, 0], lap["path"][:, 1], color="goldenrod", lw=1.5, label="path")
    ax.plot(*lap["path"][0], "ko", label="start")
    status = f"{lap['time_s']:.1f} s" if lap["completed"] else "not completed"
    ax.set_title(f"{name}: {status}, cross-track RMS {lap['cross_track_rms_m']:.2f} m")
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
axes[0].legend(loc="center", fontsize=8)
plt.show()

# %% [markdown]
# ## The lap on screen
#
# `examples/animation.py` films a lap headless, the way `RockEnv` renders `rgb_array`: PyBullet's
# TinyRenderer draws the ground from straight above (`animation.top_view`), one picture every
# `every` control steps of the policy's lap above (`animation.lap_frames`), and
# `animation.save_gif` writes the pictures as a GIF, the tape and the path so far drawn over each
# in metres. Played at one picture per `every` control periods, the GIF runs in real time. Few
# pictures keep the cell short (it prints its time); `python examples/animation.py` films one
# every 8 steps, and a turn and a jump besides.

# %%
every = 20                                                     # control steps per picture
began = time.perf_counter()
filmed = animation.lap_frames("policy", seed=0, every=every)  # rectangle.run, filmed from above
pictures = [picture for picture, _ in filmed["frames"]]
closed = np.vstack([rectangle.CORNERS, rectangle.CORNERS[:1]])


def tape_and_path(ax, k):
    """Drawn over picture k, in metres: the tape, and the path up to that picture."""
    ax.plot(closed[:, 0], closed[:, 1], color="tab:blue", lw=3, alpha=0.5)
    ax.plot(*filmed["path"][:filmed["frames"][k][1]].T, color="goldenrod", lw=1)


fps = 1 / (every * robot.RockParams().control_period_s)       # real time
gif = animation.save_gif(pictures, fps, os.path.join(examples.output_dir(None, "notebook_lap"),
                                                     "lap.gif"), tape_and_path)
print(f"{len(pictures)} pictures of the {filmed['lap']['time_s']:.1f} s lap, {fps:.1f} a second; "
      f"{gif}, {os.path.getsize(gif) / 1e3:.0f} kB, filmed in {time.perf_counter() - began:.0f} s")
display(Image(filename=gif))

# %% [markdown]
# A turn and a jump, filmed by the camera `RockEnv` follows the robot with (`examples/snapshots.py`
# picks the frames): the turn from a +x roll to a +y command, under the projection controller,
# in real time, and the jump of `robot.JumpManeuver` from the side, slowed 2.4 times.

# %%
began = time.perf_counter()
turn, *_ = snapshots.turning_frames(seconds=3.0, every_s=0.12, seed=0)
jump, _ = snapshots.jump_frames(every_s=0.024, seed=0)
out = examples.output_dir(None, "notebook_lap")
gifs = {name: animation.save_gif([rgb.astype(np.uint8) for rgb, *_ in frames], fps,
                                 os.path.join(out, f"{name}.gif"), size_in=(4.8, 3))
        for name, frames, fps in (("turn", turn, 1 / 0.12), ("jump", jump, 10))}
print(f"{len(turn)} turn and {len(jump)} jump pictures, filmed in "
      f"{time.perf_counter() - began:.0f} s")
for gif in gifs.values():
    display(Image(filename=gif))

# %% [markdown]
# ## Rough ground, scored on held-out seeds
#
# One lap is one sample. `compare.evaluate_tracking` scores a controller on episodes of random
# commands on rough ground with domain randomisation (friction, masses, motor gain drawn anew), from
# seed 200001: no training robot was ever reset with those seeds. Both controllers meet the same
# episodes, so their difference can be taken episode by episode (a paired comparison). Six
# episodes are few: the standard error says how little they decide.

# %%
scores = {name: compare.evaluate_tracking(controller, episodes=6, seed=200_001)
          for name, controller in (("projection", robot.ProjectionController()),
                                   ("policy", policy))}
for name, score in scores.items():
    print(f"{name:>10}: v.d {score['velocity_along_m_s']:.3f} +- "
          f"{score['velocity_along_standard_error']:.3f} m/s, heading error "
          f"{score['heading_error_deg']:.1f} deg")
paired = compare.paired_difference(scores, "policy")
mean, error = paired["velocity_along_m_s"]
print(f"policy - projection, paired: {mean:+.3f} +- {error:.3f} m/s")
fig, ax = plt.subplots(figsize=(6, 3))
episodes = np.arange(6)
for offset, (name, score) in zip((-0.15, 0.15), scores.items()):
    ax.bar(episodes + offset, score["per_episode_velocity_along_m_s"], width=0.3, label=name)
ax.set_xlabel("episode (seed 200001 + k)")
ax.set_ylabel("v.d (m/s)")
ax.set_title("each episode's velocity along the command, the same episodes for both")
ax.legend(fontsize=8)
plt.show()
