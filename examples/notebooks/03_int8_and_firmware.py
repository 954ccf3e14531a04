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
# calibration data are observations from the policy's own closed loop (`rollout_observations`:
# an episode on rough ground and one on flat ground); the error is measured on other episodes.

# %%
policy = agent.load_policy()                       # the shipped policy
calibration = deploy.rollout_observations(policy, episodes=2, seed=20_000)
held_out = deploy.rollout_observations(policy, episodes=1, seed=30_000)
print(f"{len(calibration)} calibration and {len(held_out)} held-out observations, "
      f"{robot.OBS_SIZE} values each, all in [{calibration.min():.2f}, {calibration.max():.2f}]")

# %% [markdown]
# ## Four weight schemes
#
# Weights are int8 with one scale per layer (**per-tensor**) or one per output neuron
# (**per-channel**). **Equalised layers** (`deploy.equalize`, after Nagel et al. 2019) first rescale
# each hidden ReLU neuron so that small-range neurons use more of the int8 levels, leaving the float
# function unchanged. `export_int8` equalises by default (`equalize_alpha=0.5`) with per-channel
# weights: the shipped scheme. `docs/RESULTS.md` measures on 3332 held-out observations: per-tensor
# 0.0070 / 0.0422 (mean / max error), per-channel alone 0.0062 / 0.0417, per-channel on equalised
# layers 0.0050 / 0.0279. Equalised layers with per-tensor weights do worse than either:
# equalising divides each neuron's incoming weights by its own factor, which a per-channel scale
# absorbs and one scale for the whole layer cannot.

# %%
schemes = {"per-tensor": (False, 0.0), "per-channel": (True, 0.0),
           "per-tensor, equalised": (False, 0.5), "per-channel, equalised (shipped)": (True, 0.5)}
models, errors = {}, {}
for name, (per_channel, alpha) in schemes.items():
    models[name] = deploy.export_int8(policy, calibration, per_channel=per_channel,
                                      equalize_alpha=alpha)
    errors[name] = deploy.action_errors(policy, deploy.Int8Policy(models[name]), held_out)
    print(f"{name:>33}: {len(models[name])} bytes, |int8 - float| mean "
          f"{errors[name]['mean_abs_error']:.4f}, max {errors[name]['max_abs_error']:.4f}")
fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 2.8), sharey=True)
for ax, key in ((ax1, "mean_abs_error"), (ax2, "max_abs_error")):
    ax.barh(list(errors), [e[key] for e in errors.values()])
    ax.set_xlabel(f"{key.replace('_', ' ')} of the action, held out")
plt.show()

# %% [markdown]
# ## The shipped scheme along one episode
#
# The float and int8 actions on the held-out episode, and the distribution of their difference.
# The actions lie in [-1, 1] (1 is a target motor velocity of 21 rad/s); the int8 output's step
# is its output scale.

# %%
int8 = deploy.Int8Policy(models["per-channel, equalised (shipped)"])
float_actions = np.array([policy(o)[0] for o in held_out])
int8_actions = np.array([int8(o)[0] for o in held_out])
fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 3.2))
seconds = np.arange(len(held_out)) * 0.012
ax1.plot(seconds, float_actions, label="float policy", lw=1.2)
ax1.plot(seconds, int8_actions, label="int8 in TFLM", lw=0.8, ls="--")
ax1.set_xlabel("time (s)")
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
written = deploy.write_firmware(models["per-channel, equalised (shipped)"],
                                out_dir="runs/notebook_firmware", source="notebook.tflite")
header = open(written["config"]).read().splitlines()
print("\n".join(header[:12]))
print(f"... ({len(header)} lines); arena {written['arena_bytes']} bytes; ops "
      f"{deploy.model_ops(int8.model_bytes)}; {agent.mac_count(policy.model)} "
      f"multiply-accumulates; {deploy.host_inference_us(int8, n=500):.0f} us per inference in "
      "the host's TFLM")
