"""Export the policy to a full-int8 TensorFlow Lite model, check it in the TFLite Micro runtime, write the firmware.

    python deploy.py policies/rock_policy.pt       # export, check, closed-loop compare, write firmware/rock/

The model is the actor alone, rebuilt in TensorFlow with the trained weights, with the clip to [-1, 1] that the
float policy applies. Its input is the 45 observation values, quantised with one scale (they all lie in [-1, 1],
paper section II-B-2); its output is the action. Everything the firmware needs from the model (quantisation
parameters, ops, arena size) is read from the model and generated into firmware/rock/, never copied by hand.
"""
import math
import os
import re
import sys
import tempfile
import time

os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")

import numpy as np
import tensorflow as tf
from tflite_micro.python.tflite_micro import runtime as tflm

import rock
import train

HERE = os.path.dirname(os.path.abspath(__file__))
SHIPPED_MODEL = os.path.join(HERE, "policies", "rock_policy_int8.tflite")
FIRMWARE_DIR = os.path.join(HERE, "firmware")
ARENA_MARGIN = 1.25
"""The firmware's arena is the host measurement times this (host pointers are 8 bytes, the ESP32's 4)."""


def rollout_observations(controller, episodes=4, seed=20_000, terrains=("rough", "flat")) -> np.ndarray:
    """Observations (N, 45) the controller meets in closed loop: what the int8 model will see on the robot."""
    rows = []
    for k in range(episodes):
        env = rock.RockEnv(terrain=terrains[k % len(terrains)], randomize=True, coast_steps=100)
        obs, _ = env.reset(seed=seed + k)
        if hasattr(controller, "reset"):
            controller.reset()
        for _ in range(int(round(env.task.episode_s / env.params.control_period_s))):
            rows.append(obs)
            obs, _, terminated, _, _ = env.step(controller(obs))
            if terminated:
                break
        env.close()
    return np.array(rows, dtype=np.float32)


def equalize(weights, biases, calibration_obs, alpha=0.5):
    """Cross-layer equalisation for ReLU MLPs (after Nagel et al. 2019, "Data-free quantization"): scale each
    hidden neuron's incoming weights and bias by 1/s and its outgoing weights by s. relu(x / s) = relu(x) / s for
    s > 0, so the function is unchanged; with s = (r / r_max)^alpha, where r is the neuron's largest activation
    on calibration_obs, small-range neurons use more of the one int8 scale their layer shares."""
    weights, biases = [w.copy() for w in weights], [b.copy() for b in biases]                 # w: (in, out)
    x = calibration_obs
    for k in range(len(weights) - 1):
        activation = np.maximum(x @ weights[k] + biases[k], 0.0)                               # (N, out)
        ranges = activation.max(axis=0)
        s = np.where(ranges > 0, (np.maximum(ranges, 1e-12) / ranges.max()) ** alpha, 1.0)   # (out,)
        weights[k], biases[k] = weights[k] / s, biases[k] / s
        weights[k + 1] = weights[k + 1] * s[:, None]
        x = activation / s
    return weights, biases


class _TfActor(tf.Module):
    """The actor MLP in TensorFlow with a fixed [1, 45] input (no Keras: a plain function of the weights)."""

    def __init__(self, model: train.ActorCritic, calibration_obs=None, alpha=0.0):
        super().__init__()
        linears = [m for m in model.actor if isinstance(m, train.nn.Linear)]
        weights = [m.weight.detach().numpy().T.astype(np.float64) for m in linears]             # (in, out)
        biases = [m.bias.detach().numpy().astype(np.float64) for m in linears]
        if alpha and model.activation == "relu":
            weights, biases = equalize(weights, biases, calibration_obs.astype(np.float64), alpha)
        self.weights_ = [tf.constant(w.astype(np.float32)) for w in weights]
        self.biases = [tf.constant(b.astype(np.float32)) for b in biases]
        self.activation = {"relu": tf.nn.relu, "elu": tf.nn.elu, "tanh": tf.tanh}[model.activation]

    @tf.function(input_signature=[tf.TensorSpec([1, rock.OBS_SIZE], tf.float32)])
    def __call__(self, obs):
        x = obs
        for k, (w, b) in enumerate(zip(self.weights_, self.biases)):
            x = tf.matmul(x, w) + b
            if k < len(self.weights_) - 1:
                x = self.activation(x)
        return tf.clip_by_value(x, -1.0, 1.0)                                          # (1, 1)


def _actor_of(policy) -> train.ActorCritic:
    model = policy.model if isinstance(policy, train.PolicyController) else policy
    first = model.actor[0]
    if first.in_features != rock.OBS_SIZE:
        raise ValueError(f"the policy takes {first.in_features} observation values; "
                         f"rock.OBS_SPEC defines {rock.OBS_SIZE}")
    return model


def export_int8(policy, calibration_obs, path=None, per_channel=True, equalize_alpha=0.5) -> bytes:
    """A full-integer model (int8 input, output and weights) calibrated on calibration_obs (N, 45); the hidden
    layers are first equalised (equalize(), exact in float) unless equalize_alpha is 0."""
    model = _actor_of(policy)
    calibration_obs = np.asarray(calibration_obs, dtype=np.float32)
    if calibration_obs.ndim != 2 or calibration_obs.shape[1] != rock.OBS_SIZE or len(calibration_obs) < 10:
        raise ValueError(f"calibration_obs has shape {calibration_obs.shape}; it must be (N >= 10, {rock.OBS_SIZE})")
    module = _TfActor(model, calibration_obs, equalize_alpha)
    converter = tf.lite.TFLiteConverter.from_concrete_functions([module.__call__.get_concrete_function()], module)
    converter.optimizations = [tf.lite.Optimize.DEFAULT]
    converter.representative_dataset = lambda: ([row[None]] for row in calibration_obs)
    converter.target_spec.supported_ops = [tf.lite.OpsSet.TFLITE_BUILTINS_INT8]
    converter.inference_input_type = tf.int8
    converter.inference_output_type = tf.int8
    converter._experimental_disable_per_channel = not per_channel      # the converter's switch for per-tensor
    model_bytes = converter.convert()
    if path:
        with open(path, "wb") as f:
            f.write(model_bytes)
    return model_bytes


def model_ops(model_bytes) -> list:
    """Names of the builtin ops the model uses (what the MicroMutableOpResolver must register)."""
    schema = tflm.schema_fb
    names = {value: name for name, value in vars(schema.BuiltinOperator).items() if not name.startswith("_")}
    model = tflm.convert_bytearray_to_object(bytearray(model_bytes))
    return sorted({names[tflm.get_builtin_code_from_operator_code(code)] for code in model.operatorCodes})


def quantize(obs, scale, zero_point) -> np.ndarray:
    """float -> int8 as the firmware does it: round half away from zero (C roundf), add zero point, clamp."""
    scaled = np.asarray(obs, dtype=np.float32) / np.float32(scale)
    rounded = np.sign(scaled) * np.floor(np.abs(scaled) + 0.5)
    return np.clip(rounded + zero_point, -128, 127).astype(np.int8)


class Int8Policy:
    """The .tflite run by the TFLite Micro runtime (the microcontroller's kernels) as a controller."""

    def __init__(self, model, arena_size=None):
        self.model_bytes = open(model, "rb").read() if isinstance(model, (str, os.PathLike)) else bytes(model)
        self.interpreter = tflm.Interpreter.from_bytes(self.model_bytes, arena_size=arena_size)
        inp, out = self.interpreter.get_input_details(0), self.interpreter.get_output_details(0)
        if tuple(inp["shape"]) != (1, rock.OBS_SIZE) or inp["dtype"] != np.int8 or out["dtype"] != np.int8:
            raise ValueError(f"model input {tuple(inp['shape'])} {inp['dtype']}, output {out['dtype']}: "
                             f"expected int8 (1, {rock.OBS_SIZE}) -> int8")
        self.input_scale = float(inp["quantization_parameters"]["scales"][0])
        self.input_zero_point = int(inp["quantization_parameters"]["zero_points"][0])
        self.output_scale = float(out["quantization_parameters"]["scales"][0])
        self.output_zero_point = int(out["quantization_parameters"]["zero_points"][0])

    def __call__(self, obs) -> np.ndarray:
        obs = np.asarray(obs, dtype=np.float32)
        if obs.shape != (rock.OBS_SIZE,):
            raise ValueError(f"observation of shape {obs.shape}; the model takes ({rock.OBS_SIZE},)")
        self.interpreter.set_input(quantize(obs, self.input_scale, self.input_zero_point)[None], 0)
        self.interpreter.invoke()
        q = int(self.interpreter.get_output(0)[0, 0])
        return np.array([np.clip((q - self.output_zero_point) * self.output_scale, -1.0, 1.0)], dtype=np.float32)


def action_errors(policy, int8: Int8Policy, obs) -> dict:
    """|int8 - float| over observations (actions in [-1, 1])."""
    float_actions = np.array([policy(o)[0] for o in obs])
    int8_actions = np.array([int8(o)[0] for o in obs])
    error = np.abs(float_actions - int8_actions)
    return {"mean_abs_error": float(error.mean()), "max_abs_error": float(error.max()), "samples": len(obs)}


def input_step_error(policy, int8: Int8Policy, obs) -> float:
    """Largest change of the float policy's action when only its input is quantised to the model's int8 input:
    the part of the int8 error that no weight scheme can remove (a steep policy fails here, not in the weights)."""
    obs = np.asarray(obs, np.float32)
    stepped = (quantize(obs, int8.input_scale, int8.input_zero_point).astype(np.float32) - int8.input_zero_point) \
        * int8.input_scale
    return float(max(abs(policy(a)[0] - policy(b)[0]) for a, b in zip(obs, stepped)))


def arena_bytes(model_bytes) -> int:
    """The tensor arena (bytes) TFLM on this host used for the model: its RecordingMicroAllocator's total, which
    it prints on the C stderr (captured here through a temporary file)."""
    interpreter = tflm.Interpreter.from_bytes(model_bytes, arena_size=1 << 20)
    interpreter.set_input(np.zeros((1, rock.OBS_SIZE), np.int8), 0)
    interpreter.invoke()
    sys.stderr.flush()
    saved = os.dup(2)
    with tempfile.TemporaryFile(mode="w+") as captured:
        os.dup2(captured.fileno(), 2)
        try:
            interpreter.print_allocations()
        finally:
            os.dup2(saved, 2)
            os.close(saved)
        captured.seek(0)
        text = captured.read()
    match = re.search(r"Arena allocation total (\d+) bytes", text)
    if not match:
        raise RuntimeError(f"TFLM did not report its arena use: {text[:200]!r}")
    return int(match.group(1))


def mac_count(model: train.ActorCritic) -> int:
    """Multiply-accumulates of one actor inference: sum of in x out over its layers."""
    return sum(m.in_features * m.out_features for m in model.actor if isinstance(m, train.nn.Linear))


def host_inference_us(int8: Int8Policy, n=2000) -> float:
    obs = np.zeros((1, rock.OBS_SIZE), np.int8)
    start = time.perf_counter()
    for _ in range(n):
        int8.interpreter.set_input(obs, 0)
        int8.interpreter.invoke()
    return (time.perf_counter() - start) / n * 1e6


def _c_array(name, data: bytes) -> str:
    rows = [", ".join(f"0x{b:02x}" for b in data[i:i + 16]) for i in range(0, len(data), 16)]
    return f"alignas(16) const unsigned char {name}[] = {{\n  " + ",\n  ".join(rows) + "\n};\n"


def write_firmware(model_bytes, out_dir=FIRMWARE_DIR, source="(bytes)", station_mac="FF:FF:FF:FF:FF:FF",
                   arena=None) -> dict:
    """Generates rock/model_data.cc (the model as a C array) and libraries/rock_core/src/rock_config.h
    (everything read from the model and from rock.py) under out_dir, beside the hand-written sketch and
    rock_core.h. Returns the paths and the values written."""
    int8 = Int8Policy(model_bytes)
    arena = arena or arena_bytes(model_bytes)
    ops = model_ops(model_bytes)
    mac = [int(part, 16) for part in station_mac.split(":")]
    if len(mac) != 6 or not all(0 <= b <= 255 for b in mac):
        raise ValueError(f"station_mac={station_mac!r} must be six hex bytes like 24:6F:28:AA:BB:CC")
    stamp = f"generated by deploy.write_firmware from {os.path.basename(str(source))}; do not edit"
    resolver_calls = {"FULLY_CONNECTED": "AddFullyConnected", "RELU": "AddRelu", "MINIMUM": "AddMinimum",
                      "MAXIMUM": "AddMaximum", "QUANTIZE": "AddQuantize", "DEQUANTIZE": "AddDequantize",
                      "RELU_N1_TO_1": "AddReluN1To1", "TANH": "AddTanh", "ELU": "AddElu"}
    unknown = [op for op in ops if op not in resolver_calls]
    if unknown:
        raise ValueError(f"the model uses ops {unknown} that write_firmware cannot register yet")
    params, projection, jump = rock.RockParams(), rock.ProjectionController(), rock.JumpManeuver()
    lines = [f"// {stamp}", "#pragma once", "#include <stdint.h>", "",
             "// Observation (paper Table 1): rock.OBS_SPEC, newest frame first.",
             f"#define ROCK_OBS_FRAME {len(rock.OBS_SPEC)}", f"#define ROCK_OBS_HISTORY {rock.OBS_HISTORY}",
             f"#define ROCK_OBS_SIZE {rock.OBS_SIZE}"]
    lines += [f"#define ROCK_OBS_{name.upper()} {k}" for k, (name, _) in enumerate(rock.OBS_SPEC)]
    lines += ["static const float ROCK_OBS_SCALE[ROCK_OBS_FRAME] = {" +
              ", ".join(f"{scale!r}f" for _, scale in rock.OBS_SPEC) + "};", "",
              "// Quantisation, read from the model's input and output tensors.",
              f"#define ROCK_INPUT_SCALE {int8.input_scale!r}f", f"#define ROCK_INPUT_ZERO_POINT {int8.input_zero_point}",
              f"#define ROCK_OUTPUT_SCALE {int8.output_scale!r}f",
              f"#define ROCK_OUTPUT_ZERO_POINT {int8.output_zero_point}", "",
              f"// Ops the model uses ({', '.join(ops)}) and the arena: host measurement {arena} B x {ARENA_MARGIN}.",
              f"#define ROCK_MODEL_OP_COUNT {len(ops)}",
              "#define ROCK_REGISTER_OPS(resolver) \\\n  " + " \\\n  ".join(
                  f"(resolver).{resolver_calls[op]}();" for op in ops),
              f"#define ROCK_ARENA_BYTES {int(math.ceil(arena * ARENA_MARGIN / 16) * 16)}", "",
              "// Action and motor model (rock.RockParams).",
              f"#define ROCK_ACTION_SCALE_RAD_S {rock.ACTION_SCALE_RAD_S!r}f",
              f"#define ROCK_CONTROL_PERIOD_US {int(round(params.control_period_s * 1e6))}",
              f"#define ROCK_VELOCITY_GAIN_V_PER_RAD_S {params.velocity_gain_v_per_rad_s!r}f",
              f"#define ROCK_VOLTAGE_LIMIT_V {params.voltage_limit_v!r}f",
              f"#define ROCK_PROJECTION_KP {projection.kp!r}f", f"#define ROCK_PROJECTION_KD {projection.kd!r}f", "",
              "// The jump (rock.JumpManeuver): aim, open-loop voltage for a time, coast.",
              f"#define ROCK_JUMP_VOLTS {jump.volts!r}f", f"#define ROCK_JUMP_SPIN_MS {int(round(jump.spin_s * 1000))}",
              f"#define ROCK_JUMP_START_ANGLE_RAD {jump.start_angle_rad!r}f", "",
              "// Safety and radio.", "#define ROCK_RADIO_TIMEOUT_MS 300", "#define ROCK_BATTERY_CUTOFF_V 20.0f",
              "static const uint8_t ROCK_STATION_MAC[6] = {" + ", ".join(f"0x{b:02X}" for b in mac) + "};", ""]
    config_path = os.path.join(out_dir, "libraries", "rock_core", "src", "rock_config.h")
    model_path = os.path.join(out_dir, "rock", "model_data.cc")
    for path in (config_path, model_path):
        os.makedirs(os.path.dirname(path), exist_ok=True)
    with open(config_path, "w") as f:
        f.write("\n".join(lines))
    with open(model_path, "w") as f:
        f.write(f"// {stamp}\n// {len(model_bytes)} bytes of TFLite flatbuffer.\n#include \"model_data.h\"\n\n")
        f.write(_c_array("g_rock_model", model_bytes))
        f.write(f"const unsigned int g_rock_model_len = {len(model_bytes)};\n")
    return {"config": config_path, "model": model_path, "arena_bytes": arena, "ops": ops,
            "input_scale": int8.input_scale, "input_zero_point": int8.input_zero_point}


def main(checkpoint, episodes=20, station_mac="FF:FF:FF:FF:FF:FF"):
    sys.path.insert(0, os.path.join(HERE, "examples"))
    import rectangle
    policy = train.load_policy(checkpoint)
    calibration = rollout_observations(policy, episodes=4, seed=20_000)
    held_out = rollout_observations(policy, episodes=4, seed=30_000)
    report = {}
    variants = {"per-tensor": (False, 0.0), "per-channel": (True, 0.0), "per-channel, equalised": (True, 0.5)}
    for name, (per_channel, alpha) in variants.items():
        model_bytes = export_int8(policy, calibration, per_channel=per_channel, equalize_alpha=alpha)
        errors = action_errors(policy, Int8Policy(model_bytes), held_out)
        report[name] = {"bytes": len(model_bytes), **errors}
        print(f"{name:>22}: {len(model_bytes)} bytes, |int8 - float| mean {errors['mean_abs_error']:.4f} "
              f"max {errors['max_abs_error']:.4f} on {errors['samples']} held-out obs")
    # Shipped: per-channel weights on equalised layers, the only variant that met max 0.05 for every policy so far.
    model_bytes = export_int8(policy, calibration, path=SHIPPED_MODEL, per_channel=True, equalize_alpha=0.5)
    int8 = Int8Policy(model_bytes)
    firmware = write_firmware(model_bytes, source=SHIPPED_MODEL, station_mac=station_mac)
    macs = mac_count(policy.model)
    report["input_step_max_error"] = input_step_error(policy, int8, held_out)
    print(f"float policy on int8-stepped inputs alone: max action change {report['input_step_max_error']:.4f}")
    print(f"model {len(model_bytes)} B, TFLM arena {firmware['arena_bytes']} B on this host, {macs} MACs, ops "
          f"{firmware['ops']}, host TFLM {host_inference_us(int8):.0f} us/inference; input scale "
          f"{int8.input_scale:.6f} zero point {int8.input_zero_point}")
    for name, controller in (("float", policy), ("int8", int8)):
        score = rock.evaluate_tracking(controller, episodes=episodes, terrain="rough", randomize=True)
        course = rectangle.run(controller, plot=False)
        report[name] = {**score, **{f"rectangle_{k}": v for k, v in course.items()}}
        print(f"{name:>5}: v.d {score['velocity_along_m_s']:.3f} m/s, heading error {score['heading_error_deg']:.1f} "
              f"deg, within 30 deg {score['within_30deg']:.2f}; rectangle {course['completed']} in {course['time_s']} s")
    report.update(macs=macs, arena_bytes=firmware["arena_bytes"])
    return report


if __name__ == "__main__":
    if len(sys.argv) < 2:
        sys.exit("usage: python deploy.py CHECKPOINT [STATION_MAC]")
    main(sys.argv[1], station_mac=sys.argv[2] if len(sys.argv) > 2 else "FF:FF:FF:FF:FF:FF")
