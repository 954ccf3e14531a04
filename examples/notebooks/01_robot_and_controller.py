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

# %%
import math

import cpu; cpu.pin()  # noqa: E702  first: the CPU kernels, before numpy and torch load
import matplotlib.pyplot as plt
import numpy as np

import agent
import robot
import rock
import shell
from examples import compare, projection_demo, rectangle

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
# `rock.RockEnv` is a Gymnasium environment: `reset` gives the first observation (45 numbers:
# three frames of the paper's Table 1), `step(action)` moves the robot one control period (12 ms).
# A controller is any function from the observation to an action in [-1, 1], the target motor
# velocity over 21 rad/s. Here the projection controller rolls the robot for 3 s on flat ground
# toward the environment's random command; `reward_terms` are the reward's parts at the last step.

# %%
controller = robot.ProjectionController()
env = rock.RockEnv(terrain="flat", coast_steps=0)     # no forced coasting (training uses it)
obs, info = env.reset(seed=0)
start = info["position"][:2].copy()
for _ in range(250):
    obs, reward, terminated, truncated, info = env.step(controller(obs))
env.close()
moved = info["position"][:2] - start
print(f"command {info['command'].round(2)}; moved {moved.round(2)} m in 3 s; "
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
# The repository ships a policy trained with PPO and the stick's teacher recipe (about 25
# minutes on two cores; notebook 2 shows the training). `agent.load_policy()` loads it, so no
# lesson waits on training. It is a controller like the projection controller: observation in,
# action out.

# %%
policy = agent.load_policy()                      # policies/rock_policy.pt
obs, _ = rock.RockEnv(terrain="flat").reset(seed=0)
print("policy:", policy(obs), " projection controller:", robot.ProjectionController()(obs))

# %% [markdown]
# ## The rectangle: the controller beside the policy
#
# The paper's experiment: an operator steers the robot round a 2 m x 3 m rectangle of tape. Here
# the tape-following operator aims 0.4 m ahead of the robot's nearest point on the tape. Time and
# cross-track error (RMS distance of the path from the tape) are in each title; the real robot
# took 80 s with its learned controller.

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
