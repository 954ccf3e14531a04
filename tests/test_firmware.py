"""The firmware's own header (firmware/libraries/rock_core/src/rock_core.h), compiled with the
host's g++, against
robot.py and deploy.py: one definition of the observation, proven equal."""
import math
import os
import re
import shutil
import subprocess

import numpy as np
import pytest

import robot
import rock
from firmware.sitl import crc8  # the station's CRC-8 in Python, written once

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..")
CORE = os.path.join(ROOT, "firmware", "libraries", "rock_core", "src")


@pytest.fixture(scope="module")
def harness(tmp_path_factory):
    if shutil.which("g++") is None:
        pytest.skip("g++ is not installed")
    binary = str(tmp_path_factory.mktemp("harness") / "harness")
    subprocess.run(["g++", "-std=c++17", "-O2", "-Wall", "-Werror", "-I", CORE,
                    os.path.join(ROOT, "tests", "firmware_harness.cpp"), "-o", binary], check=True)

    def run(lines):
        out = subprocess.run([binary], input="\n".join(lines) + "\n", capture_output=True,
                             text=True, check=True)
        return out.stdout.splitlines()
    return run


def random_states(n, seed=0, length=1.0):
    """n random states whose command has the given length (the stick's, robot.stick_command)."""
    rng = np.random.default_rng(seed)
    quats = rng.normal(size=(n, 4))
    quats /= np.linalg.norm(quats, axis=1, keepdims=True)           # (w, x, y, z), either sign of w
    angles = rng.uniform(-np.pi, np.pi, n)
    return [dict(last_action=rng.uniform(-1, 1), command=(length * math.cos(a),
                                                          length * math.sin(a)), quat_wxyz=q,
                 gyro=rng.uniform(-60, 60, 3), motor_angle=rng.uniform(-30, 30),
                 motor_velocity=rng.uniform(-80, 80))
            for q, a in zip(quats, angles)]


def line(s):
    values = [s["last_action"], *s["command"], *s["quat_wxyz"], *s["gyro"], s["motor_angle"],
              s["motor_velocity"]]
    return " ".join(f"{v:.9g}" for v in values)


def python_frame(s):
    w, x, y, z = s["quat_wxyz"]
    return robot.observation_frame(s["last_action"], s["command"], (x, y, z, w), s["gyro"],
                                  s["motor_angle"], s["motor_velocity"])


@pytest.mark.parametrize("length", [1.0, 0.75, robot.STICK_PRECISE])
def test_observation_frame_equals_the_simulators(harness, length):
    # The command is the stick's (robot.stick_command): full, between the gaits, and precise.
    states = random_states(3000, length=length)
    out = harness(["F " + line(s) for s in states])
    worst, compared = np.zeros(len(robot.OBS_SPEC)), 0
    for s, row in zip(states, out):
        values = np.array(row.split(), dtype=float)
        w, x, y, z = s["quat_wxyz"]
        if abs(1 - 2 * (x * x + y * y)) < 1e-4:
            continue  # motor axis horizontal within 1e-4: eq. (2)'s branch is decided by rounding
        worst = np.maximum(worst, np.abs(values[:15] - python_frame(s)))      # per field
        compared += 1
    assert compared > 2950
    commands = np.array([row.split()[1:3] for row in out], dtype=float)
    assert np.allclose(np.linalg.norm(commands, axis=1), length, atol=1e-6)   # not normalised
    wrong = {name: round(float(e), 6) for (name, _), e in zip(robot.OBS_SPEC, worst) if e > 1e-5}
    assert not wrong, f"rock_observation_frame differs from robot.observation_frame in {wrong}"


def test_a_wrong_sign_would_be_caught(harness):
    # What the authors' firmware got wrong: the sine of the projection angle. A flipped sign is far
    # over 1e-5.
    s = random_states(1, seed=3)[0]
    values = np.array(harness(["F " + line(s)])[0].split(), dtype=float)
    expected = python_frame(s)
    index = [name for name, _ in robot.OBS_SPEC].index("sin_projection_angle")
    assert abs(values[index] - expected[index]) <= 1e-5
    assert abs(-values[index] - expected[index]) > 1e-3


def test_history_is_newest_first_like_the_env(harness):
    states = random_states(4, seed=1, length=0.75)
    out = np.array(harness(["T 4 " + " ".join(line(s) for s in states)])[0].split(), dtype=float)
    frames = [python_frame(s) for s in states]
    expected = np.concatenate([frames[3], frames[2], frames[1]])
    assert out.shape == (robot.OBS_SIZE,) and np.abs(out - expected).max() <= 1e-5


def test_quantisation_rounds_and_clamps_like_deploy(harness):
    scale, zero_point = float(np.float32(1 / 127.5)), -1
    # float32 values (what the firmware holds), printed with 9 digits so that they reach C unchanged
    xs = np.concatenate([np.linspace(-1.2, 1.2, 501), (np.arange(-130, 130) + 0.5) * scale,
                         [-5.0, 5.0]])
    xs = xs.astype(np.float32)
    out = harness([f"Q {scale:.9g} {zero_point} {float(x):.9g}" for x in xs])
    deploy = pytest.importorskip("deploy")                 # the deploy extra
    assert [int(v) for v in out] == deploy.quantize(xs, scale, zero_point).tolist()
    assert int(harness([f"Q {scale:.9g} {zero_point} 9"])[0]) == 127
    assert int(harness([f"Q {scale:.9g} {zero_point} -9"])[0]) == -128


def test_projection_controller_and_velocity_loop_match(harness):
    env = rock.RockEnv(coast_steps=0)
    obs, _ = env.reset(seed=4)
    controller = robot.ProjectionController()
    frames, actions = [], []
    for k in range(200):
        action = controller(obs)
        frames.append(obs[:15])
        actions.append(action[0])
        obs, *_ = env.step(action if k % 50 else [0.7])
    env.close()
    out = harness(["R"] + ["A " + " ".join(f"{v:.9g}" for v in f) for f in frames])
    assert np.abs(np.array(out, dtype=float) - np.array(actions)).max() <= 1e-5
    params = robot.RockParams()
    cases = [(0.5, 3.0), (1.0, -40.0), (-0.2, 0.0), (2.0, 10.0)]
    volts = harness([f"V {a} {w}" for a, w in cases])
    for (a, w), v in zip(cases, volts):
        target = np.clip(a, -1, 1) * robot.ACTION_SCALE_RAD_S
        expected = np.clip(params.velocity_gain_v_per_rad_s * (target - w), -params.voltage_limit_v,
                           params.voltage_limit_v)
        assert float(v) == pytest.approx(expected, abs=1e-5)


def pack_units(mode, x, y, seq):
    """A version 1 packet with the stick in packet units (int16, 32767 = full stick)."""
    body = bytes([ord("R"), ord("K"), 1, mode]) + b"".join(
        int(v).to_bytes(2, "little", signed=True) for v in (x, y)) + bytes([seq])
    return body + bytes([crc8(body)])


def pack(mode, sx, sy, seq):
    return pack_units(mode, round(sx * 32767), round(sy * 32767), seq)


def firmware_command(packet):
    """robot.stick_command of the packet's stick, with rock_core.h's int16 rule: within one packet
    unit of 32767 the stick is full (int16 rounding moves its length by at most 0.71 units)."""
    units = np.frombuffer(packet[4:8], "<i2").astype(float)
    length = np.linalg.norm(units)
    return robot.stick_command(units / length if abs(length - 32767) <= 1 else units / 32767)


def parsed(harness, packets):
    """(accepted, mode, command, centred) per packet, from the firmware's parser."""
    rows = [row.split() for row in harness([f"P {p.hex() or '-'}" for p in packets])]
    return [(row[0] == "1", int(row[1]), np.array(row[2:4], dtype=float) if len(row) > 2 else
             None, len(row) > 2 and row[4] == "1") for row in rows]


def test_packets_valid_accepted_invalid_rejected(harness):
    valid = pack(2, 0.6, -0.8, 7)
    accepted = harness([f"P {valid.hex()}"])[0].split()
    assert accepted[0] == "1" and accepted[1] == "2" and accepted[4] == "0" and accepted[5] == "7"
    assert float(accepted[2]) == pytest.approx(0.6, abs=1e-4)
    assert float(accepted[3]) == pytest.approx(-0.8, abs=1e-4)
    corrupted = []
    for i in range(len(valid)):
        for flip in (0x01, 0x80, 0xFF):
            bad = bytearray(valid)
            bad[i] ^= flip
            corrupted.append(bytes(bad))
    rejected = [pack(4, 1, 0, 1), pack(1, 1, 1, 1), valid[:-1], valid + b"\x00", b""]
    out = harness([f"P {(p.hex() or '-')}" for p in corrupted + rejected])
    assert all(row == "0 255" for row in out)  # rejected and the command left untouched


def test_the_packets_stick_gives_the_command_stick_command_gives(harness):
    # Every mode, sticks from centred through the dead zone's edge, the precise clip (0.3 -> 0.5),
    # between the gaits and full, in random directions: the command and the centred flag are
    # robot.stick_command's of the stick as the packet carries it (int16).
    rng = np.random.default_rng(11)
    lengths = [0.0, 0.05, 0.099, 0.101, 0.3, robot.STICK_PRECISE, 0.75, 0.9, robot.STICK_FULL]
    cases = [(mode, length, rng.uniform(-np.pi, np.pi)) for mode in range(4) for length in lengths
             for _ in range(5)]
    packets = [pack(mode, length * math.cos(a), length * math.sin(a), 1) for mode, length, a in
               cases]
    for (mode, length, _), packet, (ok, got_mode, command, centred) in zip(
            cases, packets, parsed(harness, packets)):
        expected = firmware_command(packet)
        assert ok and got_mode == mode and centred == (expected is None), (mode, length)
        if expected is None:
            assert np.all(command == 0.0)
        else:
            assert np.abs(command - expected).max() < 1e-6, (length, command, expected)
    lengths_seen = {length: np.linalg.norm(c) for (_, length, _), (_, _, c, _) in
                    zip(cases, parsed(harness, packets))}
    assert lengths_seen[0.3] == pytest.approx(robot.STICK_PRECISE, abs=1e-6)        # the clip
    assert lengths_seen[0.75] == pytest.approx(0.75, abs=1e-4)                     # kept


def test_a_stick_longer_than_full_is_rejected_but_int16_rounding_of_full_is_not(harness):
    rng = np.random.default_rng(12)
    angles = np.concatenate([[0.0, np.pi / 4, -3 * np.pi / 4], rng.uniform(-np.pi, np.pi, 2000)])
    # A full stick in any direction arrives 32766.3 to 32767.7 units long: full, length 1 exactly
    # as Python's full stick; within one unit of 32767 too; beyond 32768 units, refused.
    full = [pack(2, math.cos(a), math.sin(a), 1) for a in angles]      # (1, 0), unit diagonals
    full += [pack_units(2, -32768, 0, 1), pack_units(2, 32767, 200, 1), pack_units(1, 0, 32766, 1)]
    too_long = [pack(2, 1, 1, 1), pack(1, 0.8, 0.7, 1), pack(0, 0.75, -0.7, 1),
                pack_units(2, 32767, 300, 1), pack_units(3, -32768, -32768, 1)]
    out = parsed(harness, full + too_long + [pack_units(2, 32765, 0, 1)])
    assert all(ok for ok, *_ in out[:len(full)])
    lengths = np.array([np.linalg.norm(c) for _, _, c, _ in out[:len(full)]])
    assert np.abs(lengths - robot.STICK_FULL).max() < 1e-6
    assert not any(ok for ok, *_ in out[len(full):-1])                   # every mode alike
    assert out[-1][0] and out[-1][2][0] == pytest.approx(32765 / 32767, abs=1e-7)  # not full


def test_a_centred_stick_keeps_the_command_the_observation_holds(harness):
    # As RockEnv.set_command: a centred stick leaves the command; the next deflection replaces it.
    packets = [pack(1, 0.6, -0.8, 1), pack(1, 0.0, 0.0, 2), pack(2, 0.05, 0.0, 3),
               pack(2, 0.0, 0.3, 4), pack(2, 1, 1, 5)]
    rows = [row.split() for row in harness([f"C {p.hex()}" for p in packets])]
    assert rows[0][0] == "1" and rows[0][3] == "0"
    assert np.allclose(np.array(rows[0][1:3], dtype=float), (0.6, -0.8), atol=1e-4)
    assert rows[1] == rows[2] == rows[0][:3] + ["1"]                    # centred: held, flagged
    assert rows[3][0] == "1" and rows[3][3] == "0"
    assert np.allclose(np.array(rows[3][1:3], dtype=float), (0.0, robot.STICK_PRECISE), atol=1e-6)
    assert rows[4] == ["0"] + rows[3][1:]                               # rejected: unchanged


def test_the_station_sends_the_stick_clipped_to_full_and_centred_in_the_dead_zone(harness):
    axes = [(0.05, 0.05), (0.0, -0.099), (0.3, 0.4), (-0.6, 0.8), (1.0, 1.0), (-1.0, 0.2),
            (0.0, 0.0)]
    out = np.array([row.split() for row in harness([f"S {x} {y}" for x, y in axes])], dtype=float)
    for (x, y), stick in zip(axes, out):
        length = math.hypot(x, y)
        expected = ((0.0, 0.0) if length < robot.STICK_DEAD_ZONE else
                    np.array([x, y]) * min(1.0, robot.STICK_FULL / length))
        assert np.abs(stick - expected).max() < 1e-6, (x, y, stick)
    sent = [pack(1, *stick, 1) for stick in out]                        # and the robot takes it
    assert all(ok for ok, *_ in parsed(harness, sent))


def test_packet_parser_survives_random_bytes(harness):
    rng = np.random.default_rng(5)
    packets = [rng.integers(0, 256, rng.integers(0, 40)).astype(np.uint8).tobytes()
               for _ in range(20000)]
    packets += [b"RK\x01" + rng.integers(0, 256, 7).astype(np.uint8).tobytes() for _ in range(5000)]
    out = harness([f"P {(p.hex() or '-')}" for p in packets])
    assert len(out) == len(packets)                              # no crash, one answer each
    for p, row in zip(packets, out):
        if row.startswith("1"):  # only a packet with a correct CRC may pass
            assert len(p) == 10 and crc8(p[:9]) == p[9] and p[:3] == b"RK\x01"


def defines(path):
    text = open(path).read()
    return dict(re.findall(r"#define (\w+) (\S+)", text)), text


def test_committed_config_holds_the_shipped_models_parameters():
    config, text = defines(os.path.join(CORE, "rock_config.h"))
    assert text.startswith("// generated by deploy.firmware_files from rock_policy_int8.tflite")
    deploy = pytest.importorskip("deploy")                 # the deploy extra
    model = deploy.Int8Policy(deploy.SHIPPED_MODEL)
    assert float(config["ROCK_INPUT_SCALE"].rstrip("f")) == pytest.approx(model.input_scale,
                                                                         rel=1e-7)
    assert int(config["ROCK_INPUT_ZERO_POINT"]) == model.input_zero_point
    assert float(config["ROCK_OUTPUT_SCALE"].rstrip("f")) == pytest.approx(model.output_scale,
                                                                          rel=1e-7)
    assert int(config["ROCK_OUTPUT_ZERO_POINT"]) == model.output_zero_point
    scales = re.search(r"ROCK_OBS_SCALE\[ROCK_OBS_FRAME\] = \{(.*)\};", text).group(1)
    observed = [float(s.rstrip("f")) for s in scales.split(", ")]
    assert observed == [scale for _, scale in robot.OBS_SPEC]
    cc = open(os.path.join(ROOT, "firmware", "rock", "model_data.cc")).read()
    assert f"g_rock_model_len = {len(model.model_bytes)};" in cc
    assert cc.count("0x") == len(model.model_bytes)


def test_jump_state_machine_follows_the_maneuver(harness):
    jump = robot.JumpManeuver()
    spin_ms = int(round(jump.spin_s * 1000))
    lines = ["J 1 0.0 0.0 0",  # held, pendulum far from the start angle: aim
             f"J 1 {jump.start_angle_rad} 0.5 10",  # aimed and still: spin at full voltage
             # still spinning just before the end
             f"J 1 {jump.start_angle_rad} 50 {10 + spin_ms - 1}",
             f"J 1 {jump.start_angle_rad} 90 {10 + spin_ms}",   # time is up: coast
             # held on: stays done, no second jump
             f"J 1 {jump.start_angle_rad} 0 {10 + spin_ms + 500}",
             "J 0 0 0 2000", "J 1 0.0 0.0 2010"]                # released re-arms: aims again
    out = [row.split() for row in harness(lines)]
    assert out[0][0] == "1" and out[0][2] == "0" and float(out[0][1]) != 0.0
    assert out[1] == ["2", f"{jump.volts:g}", "0"] and out[2] == ["2", f"{jump.volts:g}", "0"]
    assert out[3][0] == "3" and out[3][2] == "1" and out[4][0] == "3"
    assert out[5][0] == "0" and out[5][2] == "1" and out[6][0] == "1"


def stall_stream(seconds=8.0):
    """Observations of a lap (the projection controller, its actions beside them) with stalls
    written in (steps at rest on the projection angle), centred sticks and a wall."""
    from examples import rectangle
    steps = []
    controller = robot.ProjectionController()

    def recorded(obs):
        steps.append((np.array(obs, dtype=np.float32), float(controller(obs)[0])))
        return np.array([steps[-1][1]], dtype=np.float32)
    rectangle.run(recorded, seed=1, plot=False, time_limit_s=seconds)
    obs = np.stack([o for o, _ in steps])
    actions = np.array([a for _, a in steps], dtype=np.float32)
    col, n = robot.OBS_INDEX, len(obs)
    stalled = obs[-1].copy()
    stalled[col["gyro_w_rad_s"]] = 0.01
    angle = math.atan2(stalled[col["sin_motor_angle"]], stalled[col["cos_motor_angle"]]) + 0.02
    stalled[[col["sin_projection_angle"], col["cos_projection_angle"]]] = (math.sin(angle),
                                                                           math.cos(angle))
    rolling = stalled.copy()
    rolling[col["gyro_w_rad_s"]] = 2.0 * robot.OBS_SCALES[col["gyro_w_rad_s"]]
    # (observations, the controller's actions, driving): the lap, a stall, the lap (the stick
    # centred a moment), a wall (900 steps: it gives up), the stick centred (re-armed), a stall,
    # 50 steps rolling (less than clear_s), a stall
    half = n // 2

    def held(frame, steps, action=0.01, on=True):
        return np.repeat(frame[None], steps, 0), np.full(steps, action, np.float32), on
    parts = [(obs[:half], actions[:half], True), held(stalled, 150), (obs[half:], actions[half:],
             True), held(stalled, 900, -0.01), held(stalled, 10, on=False), held(stalled, 150),
             held(rolling, 50), held(stalled, 150)]
    obs, actions = (np.concatenate([part[k] for part in parts]) for k in (0, 1))
    driving = np.concatenate([np.full(len(part[0]), part[2]) for part in parts])
    driving[half + 150 + 10: half + 150 + 20] = False                  # the stick centred
    return obs, actions, driving


def test_stall_recovery_fires_on_the_same_steps_in_c_and_python(harness):
    obs, actions, driving = stall_stream()
    replay = iter(actions)
    recovery = robot.StallRecovery(lambda o: np.array([next(replay)], dtype=np.float32))
    python, fired = [], []
    for o, d in zip(obs, driving):
        python.append(float(recovery(o, stick=None if d else (0.0, 0.0))[0]))
        fired.append((recovery.fired, recovery.gave_up))
    lines = ["k"] + [f"K {int(d)} {a:.9g} " + " ".join(f"{v:.9g}" for v in o[:15])
                     for o, a, d in zip(obs, actions, driving)]
    rows = np.array([row.split() for row in harness(lines)], dtype=float)
    assert np.max(np.abs(rows[:, 0] - python)) < 1e-6
    assert [(int(k), bool(g)) for _, k, g in rows] == fired               # the same firing steps
    retries = robot.StallRecovery(None).retries
    kicks, gave_up = np.array(fired).T
    assert gave_up.any() and not gave_up[-1]                   # gave up at the wall, re-armed
    assert kicks[-1] >= 1 + retries + 2                        # and kicked twice after it
