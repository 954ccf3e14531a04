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
# # 3. int8 and the firmware chain
#
# The robot's ESP32-S3 runs the policy as a full-int8 TensorFlow Lite model in TensorFlow Lite
# Micro (TFLM). `deploy.py` rebuilds the actor in TensorFlow, calibrates the int8 ranges on
# observations the robot meets, converts it, and runs the result in the host's TFLM runtime (the
# microcontroller's kernels). This notebook does that for the shipped policy, measures the int8
# error under four weight schemes, and writes the firmware's generated files under `runs/`.
# About a minute (TensorFlow's import and four conversions take most of it).
#
# It needs the deploy extra: `pip install -e ".[deploy]"` (Linux x86_64: `tflite-micro` has no
# other wheels). Make it with `jupytext --to ipynb examples/notebooks/03_int8_and_firmware.py`.

# %%
import os

import cpu; cpu.pin()  # noqa: E702  first: the CPU kernels, before numpy and torch load
import matplotlib.pyplot as plt
import numpy as np

os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")          # TensorFlow's start-up messages

import agent
import deploy                    # without the deploy extra: an ImportError naming it
import robot
import rock

# %% [markdown]
# ## Calibration and held-out observations
#
# int8 represents each tensor with a scale and a zero point chosen from the range of values seen
# during calibration. Ranges too narrow saturate real inputs; too wide waste the 256 levels. The
# calibration data are observations from the policy's own closed loop, the sets `deploy.main`
# uses (`rollout_observations`: four episodes, rough and flat ground at full and at the precise
# stick); the error is measured on four other episodes.

# %%
policy = agent.load_policy()                       # the shipped policy
both = (robot.STICK_FULL, robot.STICK_PRECISE)     # both gaits, both terrains, as deploy.main
calibration = deploy.rollout_observations(policy, episodes=4, seed=20_000, sticks=both)
held_out = deploy.rollout_observations(policy, episodes=4, seed=30_000, sticks=both)
print(f"{len(calibration)} calibration and {len(held_out)} held-out observations, "
      f"{robot.OBS_SIZE} values each, all in [{calibration.min():.2f}, {calibration.max():.2f}]")

# %% [markdown]
# ## Four weight schemes
#
# Weights are int8 with one scale per layer (**per-tensor**) or one per output neuron
# (**per-channel**). **Equalised layers** (`deploy.equalize`, after Nagel et al. 2019) first rescale
# each hidden ReLU neuron so that small-range neurons use more of the int8 levels, leaving the float
# function unchanged. `deploy.VARIANTS` holds the three schemes `deploy.py` compares;
# `deploy.SHIPPED_VARIANT` is the one it ships, per-tensor: the smallest largest error of the
# schemes that stay within `deploy.MAX_ERROR` when calibrated on one terrain alone
# (`examples/int8_calibration.py`; calibrated on one terrain, the equalised one's largest error is
# 0.25 and 0.17). The cell below prints, as `python deploy.py policies/rock_policy.pt` does, on
# 3332 held-out observations: per-tensor 0.0064 / 0.0399 (mean / max error), per-channel 0.0061 /
# 0.0433, per-channel on equalised layers 0.0058 / 0.0333; equalised layers with per-tensor
# weights 0.0246 / 0.2135, far outside the bounds (mean 0.01, max 0.06). Equalising divides each
# neuron's incoming weights by its own factor, which a per-channel scale absorbs and one scale for
# the whole layer cannot. `export_int8`'s defaults (`per_channel=True, equalize_alpha=0.5`) are the
# equalised per-channel scheme, not the shipped one. The shipped scheme's model here is the same
# bytes as `policies/rock_policy_int8.tflite` (on the TensorFlow the deploy extra installs).

# %%
schemes = {**deploy.VARIANTS, "per-tensor, equalised": (False, 0.5)}  # name -> (per_channel, alpha)
models, errors = {}, {}
for name, (per_channel, alpha) in schemes.items():
    models[name] = deploy.export_int8(policy, calibration, per_channel=per_channel,
                                      equalize_alpha=alpha)
    errors[name] = deploy.action_errors(policy, deploy.Int8Policy(models[name]), held_out)
    shipped = " (shipped)" if name == deploy.SHIPPED_VARIANT else ""
    print(f"{name + shipped:>33}: {len(models[name])} bytes, |int8 - float| mean "
          f"{errors[name]['mean_abs_error']:.4f}, max {errors[name]['max_abs_error']:.4f}")
print("shipped scheme's model equal to policies/rock_policy_int8.tflite:",
      models[deploy.SHIPPED_VARIANT] == open(deploy.SHIPPED_MODEL, "rb").read())
fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 2.8), sharey=True)
for ax, key in ((ax1, "mean_abs_error"), (ax2, "max_abs_error")):
    ax.barh(list(errors), [e[key] for e in errors.values()])
    ax.set_xlabel(f"{key.replace('_', ' ')} of the action, held out")
plt.show()

# %% [markdown]
# ## The shipped scheme along the held-out episodes
#
# The float and int8 actions on the four held-out episodes one after another (rough, then flat
# ground at full stick, then the same at the precise stick), and the distribution of their
# difference. The actions lie in [-1, 1] (1 is a target motor velocity of 21 rad/s); the int8
# output's step is its output scale.

# %%
int8 = deploy.Int8Policy(models[deploy.SHIPPED_VARIANT])
float_actions = np.array([policy(o)[0] for o in held_out])
int8_actions = np.array([int8(o)[0] for o in held_out])
fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 3.2))
seconds = np.arange(len(held_out)) * 0.012
ax1.plot(seconds, float_actions, label="float policy", lw=1.2)
ax1.plot(seconds, int8_actions, label="int8 in TFLM", lw=0.8, ls="--")
ax1.set_xlabel("time (s), the four episodes one after another")
ax1.set_ylabel("action")
ax1.legend(fontsize=8)
ax2.hist(np.abs(int8_actions - float_actions), bins=40)
ax2.set_yscale("log")
ax2.set_xlabel("|int8 - float|")
ax2.set_ylabel("observations")
print(f"output scale {int8.output_scale:.5f} (an action step), input scale {int8.input_scale:.6f}, "
      f"zero point {int8.input_zero_point}")

# %% [markdown]
# ## The firmware's generated files
#
# Everything the firmware needs from the model is read from it and generated: the model as a C
# array, and the config header with the quantisation parameters, the observation's scales and the
# arena size measured in the host's TFLM. `deploy.py policies/rock_policy.pt --ship` writes them
# into `firmware/`; here they go under `runs/`.

# %%
written = deploy.write_firmware(models[deploy.SHIPPED_VARIANT],
                                out_dir="runs/notebook_firmware", source="notebook.tflite")
header = open(written["config"]).read().splitlines()
print("\n".join(header[:12]))
print(f"... ({len(header)} lines); arena {written['arena_bytes']} bytes; ops "
      f"{deploy.model_ops(int8.model_bytes)}; {agent.mac_count(policy.model)} "
      f"multiply-accumulates; {deploy.host_inference_us(int8, n=500):.0f} us per inference in "
      "the host's TFLM")
