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
# Micro (TFLM): every input, weight and activation an 8-bit integer, every sum a 32-bit one. This
# notebook first works through that arithmetic by hand in numpy, for one layer of the shipped
# policy and one real observation: quantising with a scale and a zero point, the int8 product
# summed in int32, and the requantisation to the next layer's int8. That part needs nothing but
# the library.
#
# Then `deploy.py` does it for the whole network: it rebuilds the actor in TensorFlow, calibrates
# the int8 ranges on observations the robot meets, converts it, and runs the result in the host's
# TFLM runtime (the microcontroller's kernels). Those cells measure the int8 error under four
# weight schemes and write the firmware's generated files under `runs/`. They **need the deploy
# extra**, `pip install -e ".[deploy]"` (TensorFlow and `tflite-micro`, whose wheels are for Linux
# x86_64 only); without it each says that it skipped. About a minute with the extra (TensorFlow's
# import and four conversions take most of it), seconds without. Make the notebook with
# `jupytext --to ipynb examples/notebooks/03_int8_and_firmware.py`.

# %% [markdown]
# ## Setup
#
# The first cell, as in notebook 1 (whose "Setup" says more): if Python does not find the library,
# pip installs it, editable, from `ROCK_REPO`: a folder or a `git+https://` URL; left at `None`,
# the environment variable `ROCK_REPO`, else `../..`, the repository this notebook sits in. On
# Colab (torch is preinstalled there) set it to the uploaded folder or to the URL; for the
# TFLite cells install the extra as well, `pip install -e "FOLDER[deploy]"`. Then
# `import cpu; cpu.pin()` pins numpy's and torch's CPU kernels before they load. Last, the cell
# looks for the deploy extra: `deploy.py` itself is always there, but it imports only where
# TensorFlow and `tflite_micro` are installed.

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
import re

import matplotlib.pyplot as plt
import numpy as np

import agent
import firmware
import robot
import rock

DEPLOY_EXTRA = all(importlib.util.find_spec(name) for name in ("tensorflow", "tflite_micro"))
if DEPLOY_EXTRA:
    os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")      # TensorFlow's start-up messages
    import deploy
else:
    deploy = None
    print("The deploy extra (TensorFlow, tflite-micro) is not installed: the numpy walk-through "
          "runs, and each cell that needs the deploy extra says that it skipped.")

# %% [markdown]
# ## int8 by hand: one layer of the shipped policy, in numpy
#
# The shipped actor's first layer, `agent.load_policy().model.actor[0]`, maps the 45 observation
# values to 512 neurons, `W x + b`, then a ReLU. Below it is computed the way an int8 model
# computes it (TFLM's FULLY_CONNECTED kernel is the same steps in C, layer after layer), for one
# real observation: the one `rock.RockEnv().reset(seed=0)` returns. The int8 scales are chosen
# from the ranges that calibration observations reach; here a short closed-loop run of the policy
# from that same reset (`deploy.rollout_observations` gives the whole network four episodes).

# %%
policy = agent.load_policy()                                # the shipped policy
layer = policy.model.actor[0]                               # Linear(45 -> 512), then a ReLU
W = layer.weight.detach().numpy().astype(np.float64)        # (512, 45)
b = layer.bias.detach().numpy().astype(np.float64)          # (512,)
env = rock.RockEnv()
x, _ = env.reset(seed=0)                                    # the observation followed below
seen, obs = [x], x
for _ in range(400):                                        # the calibration observations
    obs, _, terminated, truncated, _ = env.step(policy(obs))
    seen.append(obs)
    if terminated or truncated:
        break
env.close()
x, seen = x.astype(np.float64), np.array(seen, dtype=np.float64)
print(f"{layer}, then {policy.model.actor[1]}; {len(seen)} calibration observations "
      f"({len(seen) * env.params.control_period_s:.1f} s), values in [{seen.min():+.3f}, "
      f"{seen.max():+.3f}]")
print("x =", x.round(2))

# %% [markdown]
# ### The input: a scale and a zero point
#
# int8 stores a real value as an integer q in [-128, 127] with a scale s and a zero point z: the
# value is `s (q - z)`. The range [lo, hi] that calibration met is spread over the 256 levels:
# `s = (hi - lo) / 255` and `z = -128 - lo / s` rounded, so that lo is -128 and the real 0 is
# exactly the integer z (a zero padding or a ReLU's zero stays exact). Quantising divides by s,
# rounds, adds z and clamps; inside the range the error is at most `s / 2`. The rounding is half
# away from zero, as C's `roundf` in the firmware and `deploy.quantize` do: numpy's `np.round`
# rounds halves to even and would make z 0 instead of -1 here. The shipped model's own input
# scale and zero point are in the firmware's generated header, read by the cell to compare.

# %%
def round_half_away(values):
    """Rounds to the nearest integer, halves away from zero (C's roundf); returns floats."""
    return np.sign(values) * np.floor(np.abs(values) + 0.5)


def quantise(values, scale, zero_point):
    """float -> int8: divide by the scale, round, add the zero point, clamp to [-128, 127]."""
    return np.clip(round_half_away(values / scale) + zero_point, -128, 127).astype(np.int8)


lo, hi = min(seen.min(), 0.0), max(seen.max(), 0.0)         # the range always holds 0
s_x = (hi - lo) / 255
z_x = int(round_half_away(-128 - lo / s_x))
header = open(os.path.join(agent.HERE, "firmware", firmware.CONFIG_PATH)).read()
shipped = dict(re.findall(r"#define ROCK_INPUT_(SCALE|ZERO_POINT) (-?[0-9.]+)", header))
print(f"input: s_x = {s_x:.9f}, z_x = {z_x} (np.round: {int(np.round(-128 - lo / s_x))}); the "
      f"shipped model's: {float(shipped['SCALE']):.9f}, {shipped['ZERO_POINT']} "
      f"(firmware/{firmware.CONFIG_PATH})")
x_q = quantise(x, s_x, z_x)
x_back = s_x * (x_q.astype(np.float64) - z_x)
print("x_q =", x_q)
print(f"largest |x - s_x (x_q - z_x)|: {np.abs(x - x_back).max():.5f}; s_x / 2 = {s_x / 2:.5f}")

# %% [markdown]
# ### The weights: symmetric, one scale for the layer
#
# The weights are known before any input arrives, so their scale needs no calibration. TFLite
# makes them symmetric, z = 0 and `s_w = max |W| / 127`, so that their integers run over
# [-127, 127]. The shipped model has one weight scale per layer (per-tensor,
# `deploy.SHIPPED_VARIANT`); per-channel weights have one scale per neuron (a row of W), finer for
# the rows whose weights are small: the cell prints both rounding errors. The bias is stored in
# int32 at the scale of the products it is added to, `s_x s_w`, with zero point 0.

# %%
s_w = np.abs(W).max() / 127                                 # per-tensor: one scale
W_q = round_half_away(W / s_w).astype(np.int8)              # (512, 45), in [-127, 127]
b_q = round_half_away(b / (s_x * s_w)).astype(np.int32)     # the bias in int32
s_rows = np.abs(W).max(axis=1, keepdims=True) / 127         # per-channel: one scale a row
per_channel = np.abs(W - s_rows * round_half_away(W / s_rows)).mean()
print(f"s_w = {s_w:.6f}; W_q in [{W_q.min()}, {W_q.max()}]; b_q in [{b_q.min()}, {b_q.max()}]")
print(f"mean |W - s_w W_q| {np.abs(W - s_w * W_q).mean():.6f} per-tensor; with a scale per row "
      f"{per_channel:.6f}")

# %% [markdown]
# ### The product, summed in int32
#
# Each neuron's sum, `acc_j = sum_i W_q[j, i] (x_q[i] - z_x) + b_q[j]`, is integer arithmetic
# only. One product of two 8-bit numbers fits in 16 bits; 45 of them added do not, so the sum is
# kept in 32 bits (int32): the cell counts the neurons whose sum leaves int16's range for this one
# observation, and bounds the sum for any input. Multiplied by `s_x s_w`, the sum is the float
# layer computed on the rounded inputs and weights, to the last bits: the integer sum adds no
# error of its own. All the error so far is the rounding of x and of W.

# %%
acc = W_q.astype(np.int32) @ (x_q.astype(np.int32) - z_x) + b_q          # (512,), int32
int16 = np.iinfo(np.int16).max
widest = max(127 - z_x, z_x + 128)                          # the largest |x_q - z_x|
bound = robot.OBS_SIZE * 127 * widest + np.abs(b_q).max()
on_rounded = (s_w * W_q) @ x_back + (s_x * s_w) * b_q       # float, on the rounded x and W
print(f"acc: {acc.dtype}, |acc| up to {np.abs(acc).max()}; {np.sum(np.abs(acc) > int16)} of "
      f"{acc.size} beyond int16's {int16}; for any input at most {bound}, far inside int32's "
      f"{np.iinfo(np.int32).max}")
print(f"largest |acc s_x s_w - the float layer on the rounded x and W|: "
      f"{np.abs(acc * (s_x * s_w) - on_rounded).max():.1e}")
fig, ax = plt.subplots(figsize=(7, 2.8))
ax.hist(acc, bins=64)
ax.axvspan(-int16, int16, color="grey", alpha=0.25, label="int16's range")
ax.set_xlabel("acc_j, the int32 sum of one neuron")
ax.set_ylabel("neurons")
ax.set_title("the first layer's 512 sums for x")
ax.legend(fontsize=8)
plt.show()

# %% [markdown]
# ### Requantisation: back to int8 for the next layer
#
# The next layer takes int8 again, at this layer's output scale `s_y` and zero point `z_y`,
# calibrated like the input: the ReLU's outputs on the calibration observations run from 0 to
# their largest, so `s_y = largest / 255` and `z_y = -128`. In real numbers the sum stands for
# `acc s_x s_w`; in the output's integers that is `acc M + z_y` with `M = s_x s_w / s_y`, rounded
# and clamped to [z_y, 127]. Clamping below at z_y, the real 0, is the ReLU: the model has no
# separate ReLU op, it is fused into FULLY_CONNECTED (the ops list at the end).
#
# A microcontroller avoids even this float multiply: M, far below 1, is written `M0 2^shift`
# with M0 in [0.5, 1) held as a 31-bit integer, so that `acc M` is one 64-bit integer product
# and a rounding right shift. TFLite's kernels do this (`MultiplyByQuantizedMultiplier`, which
# breaks exact ties its own way); the cell does it both ways and counts where they agree.
# Dequantising the output, `s_y (y_q - z_y)`, then shows the whole layer's int8 error.

# %%
calibration_outputs = np.maximum(seen @ W.T + b, 0.0)      # the float layer's ReLU outputs
s_y, z_y = calibration_outputs.max() / 255, -128
M = s_x * s_w / s_y
y_q = np.clip(round_half_away(acc * M) + z_y, z_y, 127).astype(np.int8)  # the clamp at z_y: ReLU
M0, shift = np.frexp(M)                                     # M = M0 2^shift, M0 in [0.5, 1)
m0, right = int(round(M0 * 2**31)), 31 - int(shift)        # M = m0 / 2^right
product = acc.astype(np.int64) * m0                         # integers only from here
y_fixed = np.clip(((product + (1 << (right - 1))) >> right) + z_y, z_y, 127).astype(np.int8)
print(f"output: s_y = {s_y:.6f}, z_y = {z_y}; M = {M:.6e} = {m0} / 2^{right}; the integer-only "
      f"requantisation agrees with the float one on {np.sum(y_fixed == y_q)} of {y_q.size}")
y = np.maximum(W @ x + b, 0.0)                              # the float layer
y_back = s_y * (y_q.astype(np.float64) - z_y)
error, from_x_and_w = np.abs(y_back - y), np.abs(np.maximum(on_rounded, 0.0) - y)
print(f"|int8 layer - float layer| over the 512 outputs: mean {error.mean():.5f}, max "
      f"{error.max():.5f} = {error.max() / s_y:.2f} output steps; from rounding x and W alone "
      f"at most {from_x_and_w.max():.5f}, the output's own rounding at most s_y / 2 = "
      f"{s_y / 2:.5f}; {np.sum(y > 0)} neurons active for x, the largest at {y.max():.3f}")
fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 3.2))
ax1.plot(y, y_back, ".", ms=3)
ax1.plot([0, y.max()], [0, y.max()], color="grey", lw=0.8)
ax1.set_xlabel("float layer, relu(W x + b)")
ax1.set_ylabel("int8 layer, s_y (y_q - z_y)")
ax2.hist((y_back - y)[y > 0] / s_y, bins=30)
ax2.set_xlabel("int8 - float, in output steps s_y (the active neurons)")
ax2.set_ylabel("neurons")
plt.show()

# %% [markdown]
# The other layers repeat these steps: 512 to 256 and 256 to 128 neurons with the ReLU, then 128
# to the one action without it, whose int8 output is dequantised at the model's output scale.
# Each layer adds its rounding to the errors that reach it; the rest of the notebook measures the
# sum over the whole network, in TFLM, on observations held out from the calibration.

# %% [markdown]
# ## The whole network in TFLite Micro: calibration and held-out observations
#
# *Needs the deploy extra* (from here to the end).
#
# The calibration data for the whole network are observations from the policy's own closed loop,
# the sets `deploy.main` uses (`rollout_observations`: four episodes, rough and flat ground at
# full and at the precise stick); the error is measured on four other episodes. Ranges too narrow
# saturate real inputs; too wide waste the 256 levels.

# %%
if deploy is None:
    print("Skipped, needs the deploy extra: the calibration and held-out observations.")
else:
    both = (robot.STICK_FULL, robot.STICK_PRECISE)          # both gaits, both terrains
    calibration = deploy.rollout_observations(policy, episodes=4, seed=20_000, sticks=both)
    held_out = deploy.rollout_observations(policy, episodes=4, seed=30_000, sticks=both)
    print(f"{len(calibration)} calibration and {len(held_out)} held-out observations, "
          f"{robot.OBS_SIZE} values each, all in [{calibration.min():.2f}, "
          f"{calibration.max():.2f}]")

# %% [markdown]
# ## Four weight schemes
#
# *Needs the deploy extra.*
#
# Weights are int8 with one scale per layer (**per-tensor**, as in the walk-through) or one per
# output neuron (**per-channel**). **Equalised layers** (`deploy.equalize`, after Nagel et al.
# 2019) first rescale each hidden ReLU neuron so that small-range neurons use more of the int8
# levels, leaving the float function unchanged. `deploy.VARIANTS` holds the three schemes
# `deploy.py` compares; `deploy.SHIPPED_VARIANT` is the one it ships, per-tensor: the smallest
# largest error of the schemes that stay within `deploy.MAX_ERROR` when calibrated on one terrain
# alone (`examples/int8_calibration.py`; calibrated on one terrain, the equalised one's largest
# error is 0.25 and 0.17). The cell below prints, as `python deploy.py policies/rock_policy.pt`
# does, on 3332 held-out observations: per-tensor 0.0064 / 0.0399 (mean / max error), per-channel
# 0.0061 / 0.0433, per-channel on equalised layers 0.0058 / 0.0333; equalised layers with
# per-tensor weights 0.0246 / 0.2135, far outside the bounds (mean 0.01, max 0.06). Equalising
# divides each neuron's incoming weights by its own factor, which a per-channel scale absorbs and
# one scale for the whole layer cannot. `export_int8`'s defaults (`per_channel=True,
# equalize_alpha=0.5`) are the equalised per-channel scheme, not the shipped one. The shipped
# scheme's model here is the same bytes as `policies/rock_policy_int8.tflite` (on the TensorFlow
# the deploy extra installs).

# %%
if deploy is None:
    print("Skipped, needs the deploy extra: the four weight schemes, exported and run in TFLM.")
else:
    schemes = {**deploy.VARIANTS, "per-tensor, equalised": (False, 0.5)}  # (per_channel, alpha)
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
# *Needs the deploy extra.*
#
# The float and int8 actions on the four held-out episodes one after another (rough, then flat
# ground at full stick, then the same at the precise stick), and the distribution of their
# difference. The actions lie in [-1, 1] (1 is a target motor velocity of
# `robot.ACTION_SCALE_RAD_S`, 21 rad/s); the int8 output's step is its output scale. The input
# scale and zero point printed are the walk-through's `s_x` and `z_x`.

# %%
if deploy is None:
    print("Skipped, needs the deploy extra: the float and int8 actions along the episodes.")
else:
    int8 = deploy.Int8Policy(models[deploy.SHIPPED_VARIANT])
    float_actions = np.array([policy(o)[0] for o in held_out])
    int8_actions = np.array([int8(o)[0] for o in held_out])
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 3.2))
    seconds = np.arange(len(held_out)) * robot.RockParams().control_period_s
    ax1.plot(seconds, float_actions, label="float policy", lw=1.2)
    ax1.plot(seconds, int8_actions, label="int8 in TFLM", lw=0.8, ls="--")
    ax1.set_xlabel("time (s), the four episodes one after another")
    ax1.set_ylabel("action")
    ax1.legend(fontsize=8)
    ax2.hist(np.abs(int8_actions - float_actions), bins=40)
    ax2.set_yscale("log")
    ax2.set_xlabel("|int8 - float|")
    ax2.set_ylabel("observations")
    print(f"output scale {int8.output_scale:.5f} (an action step), input scale "
          f"{int8.input_scale:.6f}, zero point {int8.input_zero_point}")
    plt.show()

# %% [markdown]
# ## The firmware's generated files
#
# *Needs the deploy extra.*
#
# Everything the firmware needs from the model is read from it and generated: the model as a C
# array, and the config header with the quantisation parameters (the header the walk-through read
# its input scale from), the observation's scales and the arena size measured in the host's TFLM.
# `deploy.py policies/rock_policy.pt --ship` writes them into `firmware/`; here they go under
# `runs/`.

# %%
if deploy is None:
    print("Skipped, needs the deploy extra: the firmware's generated files.")
else:
    written = deploy.write_firmware(models[deploy.SHIPPED_VARIANT],
                                    out_dir="runs/notebook_firmware", source="notebook.tflite")
    lines = open(written["config"]).read().splitlines()
    quantisation = [line for line in lines if "_INPUT_" in line or "_OUTPUT_" in line]
    print("\n".join(lines[:3] + quantisation))
    print(f"... ({len(lines)} lines); arena {written['arena_bytes']} bytes; ops "
          f"{deploy.model_ops(int8.model_bytes)}; {agent.mac_count(policy.model)} "
          f"multiply-accumulates; {deploy.host_inference_us(int8, n=500):.0f} us per inference "
          "in the host's TFLM")
