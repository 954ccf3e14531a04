"""Export the policy to a full-int8 TensorFlow Lite model, check it in the TFLite Micro runtime,
and write the firmware's model array and config.

    python deploy.py policies/rock_policy.pt          # into runs/deploy/ (the repository untouched)
    python deploy.py policies/rock_policy.pt --ship          # into policies/ and firmware/

The clipped actor's 45 inputs share one int8 scale: all lie in [-1, 1] (paper section II-B-2).
"""
import argparse
import importlib.util
import os
import re
import sys
import tempfile
import time

if __name__ == "__main__":  # a run starts here: pin the CPU kernels before numpy and torch load
    import cpu; cpu.pin()  # noqa: E702
import numpy as np

_MISSING = [name for name in ("tensorflow", "tflite_micro")
            if importlib.util.find_spec(name) is None]
if _MISSING:
    raise ModuleNotFoundError(
        f"deploy.py needs {' and '.join(_MISSING)} (the int8 export and TFLite Micro), which "
        'the deploy extra installs: pip install -e ".[deploy]" (Linux x86_64)', name=_MISSING[0])

import agent
import firmware
import robot
import rock

HERE = os.path.dirname(os.path.abspath(__file__))
SHIPPED_MODEL = os.path.join(HERE, "policies", "rock_policy_int8.tflite")
FIRMWARE_DIR = os.path.join(HERE, "firmware")
MAX_ERROR = {"mean_abs_error": 0.01, "max_abs_error": 0.06, "input_step_max_error": 0.05}
"""Bounds on held-out observations that a model must meet to be written (actions in [-1, 1])."""


def _tflm():
    os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")
    from tflite_micro.python.tflite_micro import runtime
    return runtime


def rollout_observations(controller, episodes=4, seed=20_000, terrains=("rough", "flat"),
                         sticks=(robot.STICK_FULL,)) -> np.ndarray:
    """Observations (N, 45) met in closed loop: what the int8 model will see on the robot; episode
    k on terrains[k % T] at the stick sticks[k // T % S] (the raw controller: no stall recovery)."""
    rows = []
    for k in range(episodes):
        stick = sticks[k // len(terrains) % len(sticks)]
        env = rock.RockEnv(terrain=terrains[k % len(terrains)], randomize=True, coast_steps=100,
                           coast_random_phase=False,  # each starts at rest, as the authors' do
                           stick_range=(stick, stick))
        obs, _ = env.reset(seed=seed + k)
        if hasattr(controller, "reset"):
            controller.reset()
        terminated = truncated = False
        while not (terminated or truncated):
            rows.append(obs)
            obs, _, terminated, truncated, _ = env.step(controller(obs))
        env.close()
    return np.array(rows, dtype=np.float32)


def equalize(weights, biases, calibration_obs, alpha=0.5):
    """Cross-layer equalisation for ReLU MLPs (after Nagel et al. 2019, "Data-free quantization"):
    s = (r / r_max)^alpha per hidden neuron: small ranges use more of the layer's one int8 scale."""
    weights, biases = [w.copy() for w in weights], [b.copy() for b in biases]  # w: (in, out)
    x = calibration_obs
    for k in range(len(weights) - 1):
        activation = np.maximum(x @ weights[k] + biases[k], 0.0)  # (N, out)
        ranges = activation.max(axis=0)  # r: each neuron's largest activation on calibration_obs
        s = np.where(ranges > 0, (np.maximum(ranges, 1e-12) / ranges.max()) ** alpha, 1.0)  # (out,)
        weights[k], biases[k] = weights[k] / s, biases[k] / s  # exact as relu(x / s) = relu(x) / s
        weights[k + 1] = weights[k + 1] * s[:, None]  # undoes the 1/s downstream (s > 0)
        x = activation / s
    return weights, biases


def _tf_actor(model: agent.ActorCritic, calibration_obs=None, alpha=0.0):
    """The actor MLP as a TensorFlow function of a fixed [1, 45] input (no Keras)."""
    import tensorflow as tf
    linears = [m for m in model.actor if isinstance(m, agent.nn.Linear)]
    weights = [m.weight.detach().numpy().T.astype(np.float64) for m in linears]       # (in, out)
    biases = [m.bias.detach().numpy().astype(np.float64) for m in linears]
    if alpha and model.activation == "relu":
        weights, biases = equalize(weights, biases, calibration_obs.astype(np.float64), alpha)
    weights = [tf.constant(w.astype(np.float32)) for w in weights]
    biases = [tf.constant(b.astype(np.float32)) for b in biases]
    activation = {"relu": tf.nn.relu, "elu": tf.nn.elu, "tanh": tf.tanh}[model.activation]

    @tf.function(input_signature=[tf.TensorSpec([1, robot.OBS_SIZE], tf.float32)])
    def actor(obs):
        x = obs
        for k, (w, b) in enumerate(zip(weights, biases)):
            x = tf.matmul(x, w) + b
            if k < len(weights) - 1:
                x = activation(x)
        return tf.clip_by_value(x, -1.0, 1.0)                                          # (1, 1)
    return actor


def export_int8(policy, calibration_obs, path=None, per_channel=True, equalize_alpha=0.5) -> bytes:
    """Full-integer model (int8 input, output and weights) calibrated on calibration_obs (N, 45)."""
    model = policy.model if isinstance(policy, agent.PolicyController) else policy
    if model.actor[0].in_features != robot.OBS_SIZE:
        raise ValueError(f"the policy takes {model.actor[0].in_features} observation values; "
                         f"robot.OBS_SPEC defines {robot.OBS_SIZE}")
    calibration_obs = check_observations(calibration_obs, "calibration_obs")
    import tensorflow as tf  # the deploy extra, loaded only to convert
    actor = _tf_actor(model, calibration_obs, equalize_alpha)  # equalize() first unless alpha is 0
    converter = tf.lite.TFLiteConverter.from_concrete_functions([actor.get_concrete_function()])
    converter.optimizations = [tf.lite.Optimize.DEFAULT]
    converter.representative_dataset = lambda: ([row[None]] for row in calibration_obs)
    converter.target_spec.supported_ops = [tf.lite.OpsSet.TFLITE_BUILTINS_INT8]
    converter.inference_input_type = converter.inference_output_type = tf.int8
    converter._experimental_disable_per_channel = not per_channel  # the per-tensor switch
    model_bytes = converter.convert()
    if path:
        with open(path, "wb") as f:
            f.write(model_bytes)
    return model_bytes


def check_observations(obs, name="obs", minimum=10) -> np.ndarray:
    """obs as float32 (N >= minimum, OBS_SIZE) in [-1, 1], or ValueError on the first bad row."""
    obs = np.asarray(obs, dtype=np.float32)
    if obs.ndim != 2 or obs.shape[1] != robot.OBS_SIZE or len(obs) < minimum:
        raise ValueError(f"{name} has shape {obs.shape}; it must be (N >= {minimum}, "
                         f"{robot.OBS_SIZE})")
    bad = np.flatnonzero(~np.all(np.isfinite(obs) & (np.abs(obs) <= 1.0), axis=1))
    if len(bad):
        raise ValueError(f"{name} row {bad[0]} has values outside [-1, 1] or not finite "
                         f"(max |value| {np.nanmax(np.abs(obs[bad[0]])):.3g}); observations are "
                         "scaled and clipped to [-1, 1]")
    return obs


def model_ops(model_bytes) -> list:
    """Names of the builtin ops the model uses (what the MicroMutableOpResolver must register)."""
    tflm = _tflm()
    schema = tflm.schema_fb
    names = {value: name for name, value in vars(schema.BuiltinOperator).items()
             if not name.startswith("_")}
    model = tflm.convert_bytearray_to_object(bytearray(model_bytes))
    codes = [tflm.get_builtin_code_from_operator_code(code) for code in model.operatorCodes]
    return sorted({names[code] for code in codes})


def quantize(obs, scale, zero_point) -> np.ndarray:
    """float -> int8 as the firmware does: C roundf (half away from zero), add zero point, clamp."""
    scaled = np.asarray(obs, dtype=np.float32) / np.float32(scale)
    rounded = np.sign(scaled) * np.floor(np.abs(scaled) + 0.5)
    return np.clip(rounded + zero_point, -128, 127).astype(np.int8)


class Int8Policy:
    """A .tflite run as a controller by the TFLite Micro runtime (the microcontroller's kernels)."""

    def __init__(self, model, arena_size=None):
        is_path = isinstance(model, (str, os.PathLike))
        self.model_bytes = open(model, "rb").read() if is_path else bytes(model)
        self.interpreter = _tflm().Interpreter.from_bytes(self.model_bytes, arena_size=arena_size)
        inp, out = self.interpreter.get_input_details(0), self.interpreter.get_output_details(0)
        shape = tuple(inp["shape"])
        if shape != (1, robot.OBS_SIZE) or inp["dtype"] != np.int8 or out["dtype"] != np.int8:
            raise ValueError(f"model input {shape} {inp['dtype']}, output {out['dtype']}: "
                             f"expected int8 (1, {robot.OBS_SIZE}) -> int8")
        self.input_scale = float(inp["quantization_parameters"]["scales"][0])
        self.input_zero_point = int(inp["quantization_parameters"]["zero_points"][0])
        self.output_scale = float(out["quantization_parameters"]["scales"][0])
        self.output_zero_point = int(out["quantization_parameters"]["zero_points"][0])

    def __call__(self, obs) -> np.ndarray:
        obs = np.asarray(obs, dtype=np.float32)
        if obs.shape != (robot.OBS_SIZE,):
            raise ValueError(f"observation of shape {obs.shape}; the model takes "
                             f"({robot.OBS_SIZE},)")
        if not np.all(np.isfinite(obs)):            # int8 would silently read NaN as 0
            raise ValueError("observation has non-finite values at "
                             f"{np.flatnonzero(~np.isfinite(obs))}")
        q = self.invoke(quantize(obs, self.input_scale, self.input_zero_point))
        action = (q - self.output_zero_point) * self.output_scale
        return np.array([np.clip(action, -1.0, 1.0)], dtype=np.float32)

    def invoke(self, q) -> int:
        """The int8 output for int8 inputs q (45,): one inference, as the firmware runs it."""
        self.interpreter.set_input(np.asarray(q, np.int8)[None], 0)
        self.interpreter.invoke()
        return int(self.interpreter.get_output(0)[0, 0])


def action_errors(policy, int8: Int8Policy, obs) -> dict:
    """|int8 - float| over observations (actions in [-1, 1])."""
    float_actions = np.array([policy(o)[0] for o in obs])
    int8_actions = np.array([int8(o)[0] for o in obs])
    error = np.abs(float_actions - int8_actions)
    return {"mean_abs_error": float(error.mean()), "max_abs_error": float(error.max()),
            "samples": len(obs)}


def input_step_error(policy, int8: Int8Policy, obs) -> float:
    """Largest change of the float policy's action when only its input is int8-quantised."""
    obs = np.asarray(obs, np.float32)
    zero = int8.input_zero_point  # no weight scheme removes this: a steep policy needs retraining
    stepped = (quantize(obs, int8.input_scale, zero).astype(np.float32) - zero) * int8.input_scale
    return float(max(abs(policy(a)[0] - policy(b)[0]) for a, b in zip(obs, stepped)))


def arena_bytes(model_bytes) -> int:
    """Arena bytes one inference takes in this host's TFLM: its RecordingMicroAllocator's total."""
    int8 = Int8Policy(model_bytes, arena_size=1 << 20)  # large, so nothing caps the use
    int8.invoke(np.zeros(robot.OBS_SIZE, np.int8))
    sys.stderr.flush()
    saved = os.dup(2)  # the total is printed on the C stderr: read it through a temporary file
    with tempfile.TemporaryFile(mode="w+") as captured:
        os.dup2(captured.fileno(), 2)
        try:
            int8.interpreter.print_allocations()
        finally:
            os.dup2(saved, 2)
            os.close(saved)
        captured.seek(0)
        text = captured.read()
    match = re.search(r"Arena allocation total (\d+) bytes", text)
    if not match:
        raise RuntimeError(f"TFLM did not report its arena use: {text[:200]!r}")
    return int(match.group(1))


def host_inference_us(int8: Int8Policy, n=2000) -> float:
    start = time.perf_counter()
    for _ in range(n):
        int8.invoke(np.zeros(robot.OBS_SIZE, np.int8))
    return (time.perf_counter() - start) / n * 1e6


def firmware_files(model_bytes, source="(bytes)", station_mac="FF:FF:FF:FF:FF:FF",
                   arena=None) -> dict:
    """firmware.files of a model, its quantisation, ops and arena read from it."""
    int8 = Int8Policy(model_bytes)
    arena = arena or arena_bytes(model_bytes)
    ops = model_ops(model_bytes)
    tests = quantize(firmware.selftest_inputs(), int8.input_scale, int8.input_zero_point)  # (4, 45)
    outputs = [int8.invoke(row) for row in tests]  # the boot self-test's, from the host's TFLM
    return firmware.files(model_bytes, int8, ops, arena, tests, outputs, source, station_mac)


def write_firmware(model_bytes, out_dir=FIRMWARE_DIR, source="(bytes)",
                   station_mac="FF:FF:FF:FF:FF:FF", arena=None) -> dict:
    """firmware_files written together under out_dir. Returns their paths and the arena."""
    arena = arena or arena_bytes(model_bytes)
    files = firmware_files(model_bytes, source, station_mac, arena)
    names = {"config": firmware.CONFIG_PATH, "model": firmware.MODEL_ARRAY_PATH}
    paths = {key: os.path.join(out_dir, name) for key, name in names.items()}
    agent.write_together({paths[key]: files[name] for key, name in names.items()})
    return {**paths, "arena_bytes": arena}


VARIANTS = {"per-tensor": (False, 0.0), "per-channel": (True, 0.0),
            "per-channel, equalised": (True, 0.5)}   # name -> (per_channel, equalize_alpha)
SHIPPED_VARIANT = "per-tensor"  # the most accurate of those robust to a one-terrain calibration
# (examples/int8_calibration.py; docs/RESULTS.md, "int8 export")


def compare_variants(policy, calibration_obs, held_out_obs, variants=VARIANTS) -> dict:
    """name -> (model bytes, action_errors on held_out_obs) of each variant, one line each."""
    results = {}
    for name, (per_channel, alpha) in variants.items():
        model_bytes = export_int8(policy, calibration_obs, per_channel=per_channel,
                                  equalize_alpha=alpha)
        results[name] = model_bytes, action_errors(policy, Int8Policy(model_bytes), held_out_obs)
        errors = results[name][1]
        print(f"{name:>22}: {len(model_bytes)} bytes, |int8 - float| mean "
              f"{errors['mean_abs_error']:.4f} max {errors['max_abs_error']:.4f} on "
              f"{errors['samples']} held-out obs")
    return results


def main(checkpoint, station_mac="FF:FF:FF:FF:FF:FF", robot_mac=None, out_dir="runs/deploy",
         ship=False) -> dict:
    """Export, check against MAX_ERROR on held-out observations, then write all files together."""
    firmware.parse_mac(station_mac)                      # every input checked before any work
    if robot_mac is not None:
        firmware.parse_mac(robot_mac, "robot_mac")
    policy = agent.load_policy(checkpoint)
    both = (robot.STICK_FULL, robot.STICK_PRECISE)               # both gaits, both terrains
    calibration = rollout_observations(policy, episodes=4, seed=20_000, sticks=both)
    held_out = rollout_observations(policy, episodes=4, seed=30_000, sticks=both)
    variants = compare_variants(policy, calibration, held_out)
    report = {name: errors for name, (_, errors) in variants.items()}
    model_bytes, errors = variants[SHIPPED_VARIANT]
    int8 = Int8Policy(model_bytes)
    errors = {**errors, "input_step_max_error": input_step_error(policy, int8, held_out)}
    arena, macs = arena_bytes(model_bytes), agent.mac_count(policy.model)
    print(f"float policy on int8-stepped inputs alone: max action change "
          f"{errors['input_step_max_error']:.4f}\nmodel {len(model_bytes)} B, TFLM arena {arena} B "
          f"on this host, {macs} MACs, ops {model_ops(model_bytes)}, host TFLM "
          f"{host_inference_us(int8):.0f} us/inference; input scale {int8.input_scale:.6f} zero "
          f"point {int8.input_zero_point}")
    missed = {k: (errors[k], bound) for k, bound in MAX_ERROR.items() if not errors[k] <= bound}
    if missed:
        raise ValueError(f"the int8 model misses its error bounds (measured, bound): {missed}; "
                         "nothing written")
    model_path = SHIPPED_MODEL if ship else os.path.join(out_dir, "rock_policy_int8.tflite")
    firmware_dir = FIRMWARE_DIR if ship else os.path.join(out_dir, "firmware")
    files = {os.path.join(firmware_dir, path): text
             for path, text in firmware_files(model_bytes, model_path, station_mac, arena).items()}
    if robot_mac is not None:
        secrets_path = os.path.join(firmware_dir, firmware.SECRETS_PATH)
        existing = open(secrets_path).read() if os.path.exists(secrets_path) else None
        files[secrets_path] = firmware.secrets_file(robot_mac, existing)
    written = agent.write_together({model_path: model_bytes, **files})
    print("wrote", ", ".join(written))
    return {**report, **errors, "macs": macs, "arena_bytes": arena, "written": written}


if __name__ == "__main__":
    cli = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    cli.add_argument("checkpoint", help="a checkpoint or shipped policy (.pt)")
    cli.add_argument("station_mac", nargs="?", default="FF:FF:FF:FF:FF:FF",
                     help="the station's MAC address, like 24:6F:28:AA:BB:CC (the firmware refuses "
                          "the broadcast address FF:FF:FF:FF:FF:FF at boot)")
    cli.add_argument("--robot-mac", default=None, help="the robot's MAC (it prints it at boot): "
                     "writes rock_secrets.h with the pairing keys, kept across runs and out of git")
    cli.add_argument("--out-dir", default="runs/deploy", help="where to write unless --ship")
    cli.add_argument("--ship", action="store_true", help="write policies/, firmware/ in the repo")
    args = cli.parse_args()
    try:
        main(args.checkpoint, args.station_mac, args.robot_mac, args.out_dir, args.ship)
    except (ValueError, FileNotFoundError) as error:
        sys.exit(f"deploy.py: {error}")
