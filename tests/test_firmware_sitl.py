"""rock.ino itself, compiled on the host (firmware/sitl/), steering the simulated robot:
the simulator's firmware_loop against the sketch on one trajectory, and faults played through the
sketch's real glue. Times are from the end of setup() (t = 0); the robot steps every 12 ms."""
import math
import shutil

import numpy as np
import pytest

import firmware
import robot
import rock
from firmware import sitl

pytestmark = pytest.mark.skipif(shutil.which("g++") is None, reason="g++ is not installed")
# The sketch's inference runs in the host's TFLite Micro: without the deploy extra the file skips
# with deploy's message (which extra to install).
deploy = pytest.importorskip("deploy")
PERIOD_S = 0.012


@pytest.fixture(scope="module", autouse=True)
def built():
    """The sketch and the world compiled once for this file (about 5 s with g++ -O1)."""
    return sitl.build()


def reset(env, seed=0):
    # Leaned 0-30 degrees: a shell exactly on its side has w_z = 0, where eq. (2)'s branch (+pi
    # when w_z < 0) is decided by float rounding, differently in float32 and float64.
    return env.reset(seed=seed, options={"position": (0.0, 0.0), "yaw": 0.0,
                                         "command": (1.0, 0.0)})


def drive(seconds, events=(), setup=None, battery_v=None, hold=True, station=None,
          operator=lambda p, t: (sitl.PROJECTION, (1.0, 0.0)), budget=None):
    """The sketch for seconds, by default in projection mode at full stick towards +x;
    setup(sitl) before boot; budget: firmware.FIRMWARE_BUDGET_US's entries to change."""
    s = sitl.Sitl(budget={**firmware.FIRMWARE_BUDGET_US, **(budget or {})})
    if setup:
        setup(s)
    env = rock.RockEnv(coast_steps=0, max_lean_deg=30.0)
    reset(env)
    station = station or sitl.Station()
    try:
        log = sitl.cosimulate(env, s, station, seconds, battery_v=battery_v, hold=hold,
                              operator=operator, events=events)
    finally:
        env.close()
    driving = ~np.isnan(log["volts"])
    return s, log, driving, station


def first(times, mask, after=0.0):
    hits = times[mask & (times >= after)]
    return float(hits[0]) if len(hits) else math.inf


def test_sitl_and_the_simulators_firmware_loop_apply_the_voltage_alike():
    # The simulator's firmware_loop (voltage law once a step, from the speed read at the step's
    # start, applied action_delay_s later) against the sketch: same pose, same projection
    # controller, IMU reports unquantised and on the steps' grid. The delay comes from the one
    # budget: projection mode's 3.53 ms lands on the same 3 ms physics step as its default.
    assert round(firmware.firmware_delay_s() / 0.003) == round(robot.RockParams().action_delay_s /
                                                             0.003) == 1
    s, log, _, _ = drive(0.75, setup=lambda s: s.set("imu_quantize", 0))
    env = rock.RockEnv(coast_steps=0, max_lean_deg=30.0,
                       params=robot.RockParams(firmware_loop=True))
    obs, _ = reset(env)
    controller, positions = robot.ProjectionController(), []
    for _ in range(50):
        obs, *_, info = env.step(controller(obs))
        positions.append(info["position"])
    env.close()
    sitl_positions = log["position"][3::4][:50]              # every 4th physics step: a step's end
    gap = np.linalg.norm(np.array(positions) - sitl_positions, axis=1)
    moved = np.linalg.norm(np.array(positions[-1]) - positions[0])
    assert moved > 0.05 and gap.max() < 1e-5, (moved, gap.max())   # float32 against float64


def test_policy_mode_actions_are_the_python_int8_models_on_the_firmwares_observation():
    # Every telemetry packet carries the action of its step; the step's inference input is the
    # firmware's int8 observation. deploy.Int8Policy on that observation (dequantised) must give
    # the same action within one int8 step (the output scale).
    station = sitl.Station()
    s = sitl.Sitl()
    env = rock.RockEnv(coast_steps=0, max_lean_deg=30.0)
    reset(env)
    sitl.cosimulate(env, s, station, 1.5, operator=lambda p, t: (sitl.POLICY, (0.0, 1.0)))
    env.close()
    model = deploy.Int8Policy(deploy.SHIPPED_MODEL)
    assert s.model_len == len(model.model_bytes) and len(s.inferences) > 50
    compared = 0
    for at, fields in station.heard:
        before = [q for t, q, _ in s.inferences if t <= at]
        if fields["mode"] != sitl.POLICY or not before:
            continue
        obs = (before[-1].astype(np.float32) - model.input_zero_point) * model.input_scale
        assert abs(model(obs)[0] - fields["action"]) <= model.output_scale + 1e-6
        compared += 1
    assert compared >= 5


MODE_NAMES = {sitl.PROJECTION: "projection", sitl.POLICY: "policy"}
CENTRED = 0x80                          # rock_core.h's ROCK_FLAG_CENTRED


def step_of_check(mode, checks):
    """For each physics check (3 ms apart from t = 0, the sketch run 1.5 ms past it), the control
    step whose voltage the module holds then: a step starts on every 4th check and its voltage
    arrives firmware.firmware_delay_s (weights in flash, as rock.ino keeps them) after its start."""
    delay_ms = firmware.firmware_delay_s(MODE_NAMES[mode], "flash") * 1e3
    first = math.ceil((delay_ms - 1.5) / 3)                 # the first check that sees it
    return (np.arange(checks) - first) // 4


@pytest.mark.parametrize("mode", [sitl.PROJECTION, sitl.POLICY])
def test_a_centred_stick_holds_target_velocity_zero_within_one_step(mode):
    # The operator lets go of the stick at 1.0 s: the station sends (0, 0), and the first step
    # that starts after the packet arrives holds action 0 as RockEnv does: the velocity loop with
    # target 0, V = clip(-kv w) from the step's own motor velocity (not coast, which would let the
    # pendulum swing), in telemetry action 0 and the centred flag.
    release_s, params = 1.0, robot.RockParams()
    s, log, driving, station = drive(1.5, operator=lambda p, t: (
        mode, (0.0, 0.0) if t >= release_s else (1.0, 0.0)))
    start, t, volts = log["start_us"], log["check_t_s"], log["volts"]
    arrived_s = (min(at for at, packet in station.deliveries if packet[4:8] == bytes(4))
                 - start) * 1e-6
    assert release_s <= arrived_s <= release_s + 0.020 + 0.001 + 0.003      # the next station tick
    step = step_of_check(mode, len(t))
    velocity = log["sensors"][:, sitl.SENSORS.index("motor_velocity")]
    target_zero = np.clip(-params.velocity_gain_v_per_rad_s * velocity[np.maximum(4 * step, 0)],
                          -params.voltage_limit_v, params.voltage_limit_v)
    gap = np.abs(volts - target_zero)
    # A step starts within 12 ms of the packet's arrival and its voltage is in firmware_delay_s
    # later: from then on every check holds target 0.
    held = t >= arrived_s + PERIOD_S + firmware.firmware_delay_s(MODE_NAMES[mode], "flash")
    assert driving[held].all(), "the motor coasted after the stick was centred"
    assert gap[held].max() < 1e-4, (f"after the stick was centred the motor's voltage is up to "
                                    f"{gap[held].max():.2f} V from the velocity loop's with "
                                    "target 0")
    assert gap[(t > 0.5) & (t < release_s)].max() > 0.5                   # the controller drove
    heard = [(at, f) for at, f in station.heard if f["mode"] == mode]
    after = [f for at, f in heard if (at - start) * 1e-6 >= arrived_s + PERIOD_S]
    before = [f for at, f in heard if 0.5 < (at - start) * 1e-6 < release_s]
    assert after and all(f["action"] == 0.0 and f["flags"] == CENTRED for f in after)
    assert before and not any(f["flags"] & CENTRED or f["action"] == 0.0 for f in before)
    if mode == sitl.POLICY:      # the observation holds the last command, as RockEnv.set_command
        model = deploy.Int8Policy(deploy.SHIPPED_MODEL)
        full_x = deploy.quantize(np.array([1.0, 0.0]), model.input_scale, model.input_zero_point)
        late = [q for at, q, _ in s.inferences if (at - start) * 1e-6 > arrived_s + PERIOD_S]
        columns = [robot.OBS_INDEX["command_x"], robot.OBS_INDEX["command_y"]]
        assert late and all(np.array_equal(q[columns], full_x) for q in late)


def name_of(i):
    """The observation input i: its field and frame (0 the newest)."""
    return f"{robot.OBS_SPEC[i % len(robot.OBS_SPEC)][0]}, frame {i // len(robot.OBS_SPEC)}"


@pytest.mark.parametrize("deflection", [0.75, 0.3])
def test_a_non_unit_stick_reaches_the_policy_as_rock_stick_command_gives_it(deflection):
    # The stick at 0.75 (between the gaits: the command keeps its length) and 0.3 (below the
    # precise gait: the command's length is 0.5), towards (0.6, 0.8). Every inference input of the
    # sketch is robot.observation_frame's three newest frames, built from the sensors the world
    # read at those steps' starts, quantised as deploy.quantize does: the command exactly, the
    # rest within one int8 step (float32 against float64).
    model = deploy.Int8Policy(deploy.SHIPPED_MODEL)
    s, log, _, station = drive(1.0, setup=lambda s: s.set("imu_quantize", 0),
                               operator=lambda p, t: (sitl.POLICY, (0.6 * deflection,
                                                                    0.8 * deflection)))
    stick = np.frombuffer(station.sent[-1][4:8], "<i2") / 32767        # as the packet carries it
    command = robot.stick_command(stick)
    assert np.linalg.norm(command) == pytest.approx(max(deflection, robot.STICK_PRECISE), abs=1e-4)
    start, sensors = log["start_us"], log["sensors"]
    inputs, actions = {}, {}                   # step -> its int8 input, its action (float32)
    for at, q, output in s.inferences:
        if at < start:
            continue                                        # setup()'s self-test of the model
        n = (at - start) // 12_000
        inputs[n] = q
        actions[n] = np.clip(np.float32(output - model.output_zero_point) *
                             np.float32(model.output_scale), -1, 1)

    def frame(n):
        w, x, y, z, *gyro, angle, velocity = sensors[4 * n].astype(float)
        return robot.observation_frame(float(actions.get(n - 1, 0.0)), command, (x, y, z, w),
                                       gyro, angle, velocity)

    def w_z(n):
        w, x, y, z = sensors[4 * n][:4].astype(float)
        return 1 - 2 * (x * x + y * y)

    columns = [h * len(robot.OBS_SPEC) + robot.OBS_INDEX[name] for h in range(robot.OBS_HISTORY)
               for name in ("command_x", "command_y")]
    compared, off_by_one, last = 0, 0, None
    for n, q in inputs.items():
        frames = [n, n - 1, n - 2]
        if not all(m in inputs for m in frames[1:]) or min(abs(w_z(m)) for m in frames) < 1e-3:
            continue        # a frame from before policy mode, or eq. (2)'s branch by rounding
        expected = deploy.quantize(np.concatenate([frame(m) for m in frames]), model.input_scale,
                                   model.input_zero_point).astype(int)
        assert np.array_equal(q[columns], expected[columns]), (n, q[columns], expected[columns])
        wrong = np.flatnonzero(np.abs(q.astype(int) - expected) > 1)
        assert not wrong.size, (f"step {n}: the sketch's inputs differ from the simulator's in "
                                f"{[name_of(i) for i in wrong]} (int8 {q[wrong].tolist()} "
                                f"against {expected[wrong].tolist()})")
        compared, off_by_one, last = compared + 1, off_by_one + int((q != expected).sum()), q
    assert compared >= 40 and off_by_one <= 0.01 * compared * robot.OBS_SIZE, (compared, off_by_one)
    unit = deploy.quantize(np.tile(command / np.linalg.norm(command), 3), model.input_scale,
                           model.input_zero_point)
    assert not np.array_equal(unit, last[columns])        # a normalised command would not pass


def test_a_hang_in_the_imus_start_reboots_by_the_watchdog_and_the_next_boot_drives():
    # The BNO085's product-ID reply is lost at the first begin_I2C, which then waits for ever: the
    # watchdog, armed from power-on at 2 s, reboots the ESP32, whose second begin_I2C succeeds.
    s, log, driving, _ = drive(1.0, setup=lambda s: s.set("imu_lose_prodid", 1))
    assert s.boots == 2 and "task watchdog" in s.panics[0][1]
    assert driving[log["check_t_s"] > 0.5].all()


def test_an_imu_that_comes_late_is_found_without_a_reset():
    # No BNO085 at boot; it answers from 1.0 s: the loop looks for it every second and drives.
    s, log, driving, _ = drive(4.0, setup=lambda s: s.set("imu_present", 0),
                               events=[(1.0, lambda s, _: s.set("imu_present", 1))])
    t = log["check_t_s"]
    assert not driving[t < 1.0].any() and driving[t > 2.6].all() and s.boots == 1
    assert "rock: BNO085 found" in log["serial"]


def test_a_bus_held_by_sda_low_is_clocked_free_and_the_robot_drives_again():
    # From 1.0 s a slave holds SDA low: every transfer times out (5 ms, Wire's timeout as set),
    # the IMU goes stale and the robot coasts; the stale IMU's probe finds the bus held, and the
    # sketch clocks SCL until SDA is released; reports come again, without a reboot.
    s, log, driving, station = drive(2.0, events=[(1.0, lambda s, _: s.set("sda_stuck", 1))])
    t = log["check_t_s"]
    assert driving[(t > 0.5) & (t < 1.0)].all()
    stop = first(t, ~driving, 1.0)
    assert stop <= 1.0 + 0.024 + 0.012 + 0.012 + 0.010            # stale, plus the timeouts
    assert driving[t > 1.3].all() and s.boots == 1
    assert "rock: the I2C bus was held (SDA low): clocked free" in log["serial"]


@pytest.mark.parametrize("nack_ms, reboots", [(150, 0), (250, 1)])
def test_a_nack_between_the_probe_and_the_enable(nack_ms, reboots):
    # The BNO085 resets at 1.0 s; the enable that follows passes its probe, then is NACKed for
    # nack_ms: shtp_send retries for as long (shtp.c 309-314) and the loop blocks. The module
    # coasts by its own 0.1 s timeout; past the watchdog's 200 ms the ESP32 reboots, and the next
    # boot's begin_I2C brings the IMU back, without a hand reset. Either way it drives again.
    def reset_then_nack(s, _):
        s.set("imu_reset_at_us", s.now_us())
        s.set("imu_nack_on_enable_us", nack_ms * 1000)
    s, log, driving, _ = drive(3.0, events=[(1.0, reset_then_nack)])
    t = log["check_t_s"]
    assert s.stat("module_timeouts") == 1 and s.boots == 1 + reboots
    assert not driving[(t > 1.0 + 0.012 + 0.1 + 0.012) & (t < 1.0 + nack_ms / 1000)].any()
    assert driving[t > 2.5].all()


def test_imu_absent_at_boot_coasts_and_says_why():
    s, log, driving, _ = drive(1.0, setup=lambda s: s.set("imu_present", 0))
    assert s.panics == [] and s.boots == 1 and not driving.any()
    assert "BNO085 not found" in log["serial"] and "no BNO085: the IMU stays stale" in log["serial"]


def test_imu_stalling_mid_run_coasts_within_the_freshness_limit():
    # Reports stop at 1.0 s. The last was read by the step at most 12 ms later; 24 ms after it the
    # IMU is stale, the next step (<= 12 ms) coasts, and its command takes 0.96 ms on the UART.
    stall_s = 1.0
    s, log, driving, _ = drive(1.5, events=[(stall_s, lambda s, _: s.set(
        "imu_stall_from_us", s.now_us()))])
    t = log["check_t_s"]
    assert driving[(t > 0.5) & (t < stall_s)].all()
    stop = first(t, ~driving, stall_s)
    assert stop <= stall_s + 0.012 + 0.024 + 0.012 + 0.003
    assert not driving[t >= stop].any() and s.panics == []


def test_a_nacked_report_enable_is_retried_without_hanging_the_loop():
    # The BNO085 resets itself at 1.0 s (the next step reads its reset) and from 15 ms later NACKs
    # its address for 200 ms, as the sketch enables the report again. The library's transport
    # would retry the enable's write for all that time; the sketch probes first and coasts.
    marks = {}

    def reset_and_nack(s, _):
        marks["loops"] = s.stat("loops")
        s.set("imu_reset_at_us", s.now_us())
        s.set("imu_nack_from_us", s.now_us() + 15_000)
        s.set("imu_nack_until_us", s.now_us() + 215_000)
    s, log, driving, _ = drive(1.6, events=[(1.0, reset_and_nack), (1.1, lambda s, _: marks.update(
        middle=s.stat("loops")))])
    t = log["check_t_s"]
    assert s.panics == [] and s.boots == 1
    assert marks["middle"] - marks["loops"] >= 7                    # 100 ms: 8 steps went round
    assert not driving[(t > 1.05) & (t < 1.2)].any()
    assert driving[(t > 1.3) & (t < 1.6)].all()                     # reports flow again
    assert "refuses the report" in log["serial"]


def test_a_motor_reply_later_than_the_wait_is_not_used():
    # From 1.0 s the module answers 5 ms late: every velocity and angle reply misses the 5 ms wait
    # and reaches the next step's start, 12 ms old. Dropped and counted, the motor goes stale (36
    # ms) and coasts; before the fix each step took the previous step's reply as fresh.
    s, log, driving, _ = drive(3.0, events=[(1.0, lambda s, _: s.set("motor_latency_us", 5000))])
    t = log["check_t_s"]
    assert driving[(t > 0.5) & (t < 1.0)].all()
    assert first(t, ~driving, 1.0) <= 1.0 + 0.036 + 0.012 + 0.012 + 0.003
    assert not driving[t > 1.1].any()
    assert "motor replies came after the 5000 us wait (dropped)" in log["serial"]


def missed_share(station, log):
    """The share of steps since boot whose motor replies missed the wait (telemetry)."""
    return station.heard[-1][1]["motor_missed"] / (log["check_t_s"][-1] / PERIOD_S)


@pytest.mark.parametrize("latency_us", [0, 500, 1000])
@pytest.mark.parametrize("mode", [sitl.PROJECTION, sitl.POLICY])
def test_motor_replies_are_read_as_they_arrive_at_module_latencies_up_to_1_ms(mode, latency_us):
    # The stand-in's receiver passes bytes on as arduino-esp32's driver does (world.cpp,
    # uart_receive); rock.ino sets a one-byte threshold, so each reply is read as it ends.
    s, log, driving, station = drive(
        2.0, setup=lambda s: s.set("motor_latency_us", latency_us),
        operator=lambda p, t: (mode, (robot.STICK_PRECISE, 0.0)))
    assert driving[log["check_t_s"] > 0.5].all()
    assert missed_share(station, log) <= 0.05


@pytest.mark.parametrize("mode", [sitl.PROJECTION, sitl.POLICY])
def test_at_a_module_latency_of_1_5_ms_the_robot_drives_as_at_0(mode):
    s, log, driving, station = drive(
        2.0, setup=lambda s: s.set("motor_latency_us", 1500),
        operator=lambda p, t: (mode, (robot.STICK_PRECISE, 0.0)))
    assert driving[log["check_t_s"] > 0.5].all() and missed_share(station, log) <= 0.05


def test_at_a_module_latency_of_2_5_ms_the_angle_misses_the_wait_and_the_robot_coasts():
    # The degradation past 2.4 ms: the angle's reply ends after the 5 ms wait on every step, the
    # motor counts as stale and the robot coasts, saying so (firmware/README.md, Safety built in).
    s, log, driving, station = drive(2.0, setup=lambda s: s.set("motor_latency_us", 2500))
    assert not driving.any() and missed_share(station, log) > 0.95
    assert "motor replies came after the 5000 us wait (dropped)" in log["serial"]


@pytest.mark.parametrize("inference_us, latency_us, every_step", [
    (6500, 1000, True), (8000, 0, True), (8000, 1000, False)])
def test_policy_mode_at_its_worst_case_runs_every_other_step_and_stays_fresh(
        inference_us, latency_us, every_step):
    # Inference from flash at the budget's 6.5 ms or the worst case's 8 ms, the module answering 0
    # or 1 ms late. Where sensing, inference and the command's 11 bytes do not fit the 12 ms
    # period, the step after an inference holds its action and commands at once: the policy runs
    # every other step, every step on fresh motor data, no step overrunning.
    s, log, driving, station = drive(
        3.0, setup=lambda s: s.set("motor_latency_us", latency_us),
        budget={"inference_flash": inference_us},
        operator=lambda p, t: (sitl.POLICY, (robot.STICK_PRECISE, 0.0)))
    steps = log["check_t_s"][-1] / PERIOD_S
    assert driving[log["check_t_s"] > 0.5].all()
    assert missed_share(station, log) <= 0.05 and station.heard[-1][1]["overruns"] == 0
    share = len(s.inferences) / steps
    assert share > 0.95 if every_step else 0.45 < share < 0.55
    assert ("the policy runs every other step" in log["serial"]) != every_step


def test_without_the_receive_threshold_a_steps_replies_come_together_and_too_late():
    # The driver's defaults (120 bytes or 2 idle symbols) kept, as by a sketch that never set them:
    # with the module answering 1.5 ms late, the three replies come together after the battery's,
    # past the 5 ms wait, on every step: the motor is stale and the robot never drives.
    def setup(s):
        s.set("motor_latency_us", 1500)
        s.set("uart_config_ignored", 1)
    s, log, driving, station = drive(2.0, setup=setup)
    assert not driving.any()
    assert missed_share(station, log) > 0.95
    assert "motor replies came after the 5000 us wait (dropped)" in log["serial"]


def test_the_modules_flash_is_written_only_when_its_timeout_differs():
    # A module with another timeout saved gets ours saved once; the watchdog's reboot (the loop
    # hangs at 1.0 s) finds it set and writes nothing. A module that holds ours is never written.
    s, log, driving, _ = drive(3.0, events=[(1.0, lambda s, _: s.set("hang_at_us", s.now_us()))],
                               setup=lambda s: s.set("module_saved_timeout_s", 0.5))
    assert s.boots == 2 and s.stat("module_saves") == 1
    assert "timeout was 0.500 s (nan: no reply): 0.100 s saved" in log["serial"]
    assert driving[log["check_t_s"] > 2.5].all()
    s, log, driving, _ = drive(1.0, setup=lambda s: s.set("module_saved_timeout_s", 0.1))
    assert s.stat("module_saves") == 0 and "saved" not in log["serial"]


@pytest.mark.parametrize("timeout_set", [True, False])
def test_a_usb_host_that_stops_reading_never_stalls_the_loop(timeout_set):
    # From 1.0 s the USB host is attached but not reading, and the module answers 5 ms late, so the
    # sketch has something to say every second. HWCDC's TX ring (256 bytes) fills; a write that
    # does not fit waits tx_timeout_ms: rock.ino's 0 drops it at once, and the loop keeps its
    # period. With HWCDC's 100 ms kept, that write stalls the loop for 8 steps (overruns).
    def stall(s, _):
        s.set("serial_host_stalled", 1)
        s.set("motor_latency_us", 5000)
    s, log, driving, station = drive(
        8.0, events=[(1.0, stall)],
        setup=None if timeout_set else lambda s: s.set("serial_timeout_ignored", 1))
    overruns = station.heard[-1][1]["overruns"]
    assert overruns == 0 if timeout_set else overruns >= 1


@pytest.mark.parametrize("call, drives, says", [
    ("Wire.begin", False, "Wire.begin failed"),
    ("WiFi.mode", False, "ESP-NOW start failed: the link stays lost"),
    ("esp_now_init", False, "ESP-NOW start failed: the link stays lost"),
    ("esp_task_wdt", False, "refusing to run: the task watchdog could not be started"),
    ("esp_now_send", False, "telemetry packets refused by ESP-NOW (dropped)"),
    ("model_version", True, "the model's schema is version 4, this TFLite Micro reads 3")])
def test_a_failing_call_is_said_and_leaves_a_safe_robot(call, drives, says):
    # Each call the sketch makes at boot or every step, failing as its library reports it: the
    # robot says so and drives only where the failure costs no safety (a model of another schema:
    # projection mode still drives). Telemetry carries the robot's nonce, which the station's
    # commands must echo: with every send refused the link never comes up, and the robot coasts.
    s, log, driving, _ = drive(2.0, setup=lambda s: s.set(f"fail:{call}", 1), hold=False)
    assert says in log["serial"]
    assert driving[log["check_t_s"] > 0.5].all() if drives else not driving.any()


def test_an_arena_too_small_for_the_model_leaves_policy_mode_coasting():
    # AllocateTensors needs the model's measured arena; 100 kB more than the firmware's fails it.
    s, log, driving, _ = drive(1.0, setup=lambda s: s.set("arena_extra_bytes", 100_000),
                               hold=False, operator=lambda p, t: (sitl.POLICY, (1.0, 0.0)))
    assert "AllocateTensors failed" in log["serial"] and not driving.any() and not s.inferences


def test_a_model_of_another_schema_leaves_policy_mode_coasting():
    s, log, driving, _ = drive(1.0, setup=lambda s: s.set("fail:model_version", 1), hold=False,
                               operator=lambda p, t: (sitl.POLICY, (1.0, 0.0)))
    assert not driving.any() and not s.inferences


def test_the_micros_wrap_at_71_minutes_passes_unnoticed():
    # micros() starts 1.5 s before its wrap (2^32 us, 71.6 minutes after a boot; millis(), from
    # the same 64-bit timer, goes on): the schedule and the motor's wait take differences of
    # micros(), so the robot drives through the wrap without an overrun or a missed reply.
    s, log, driving, station = drive(3.0, setup=lambda s: s.set("clock_offset_us",
                                                                 2**32 - 1_500_000))
    assert driving[log["check_t_s"] > 0.5].all()
    assert station.heard[-1][1]["overruns"] == 0 and station.heard[-1][1]["motor_missed"] == 0


def test_a_jump_through_the_sketch_spins_through_a_sag_it_can_afford():
    # The pack reads 21.5 V, then rests at 20.6 V; the jump button is held from 2.5 s, and from
    # the spin's first step the pack reads 17 V: the average crosses the 20 V cutoff mid-spin, the
    # spin still runs its 360 ms at 15 V (30 steps), then the robot stops (low battery).
    world = {}

    def battery_v(t_s):
        volts = world["sitl"].motor() if "sitl" in world else None
        world["spinning"] = world.get("spinning") or (volts is not None and volts > 14.9)
        return 17.0 if world["spinning"] else 21.5 if t_s < 0.05 else 20.6
    s, log, driving, station = drive(
        4.5, setup=lambda s: world.update(sitl=s), battery_v=battery_v, hold=False,
        operator=lambda p, t: (sitl.JUMP if t >= 2.5 else sitl.STOP, (1.0, 0.0)))
    spin = np.isclose(log["volts"], 15.0)
    assert round(spin.sum() * 0.003 / PERIOD_S) == 30                  # the whole spin
    t = log["check_t_s"]
    assert not driving[t > first(t, spin) + 0.4].any()                  # then stopped
    assert station.heard[-1][1]["flags"] & 0x02                         # low battery


def test_link_lost_coasts_within_300_ms():
    s, log, driving, station = drive(2.0, events=[(1.0, lambda s, st: setattr(st, "silent",
                                                                                True))])
    t = log["check_t_s"]
    last_packet_s = (station.last_delivery_us - log["start_us"]) * 1e-6
    stop = first(t, ~driving, 1.0)
    assert driving[(t > 0.5) & (t < 1.0)].all() and not driving[t >= stop].any()
    assert 0.252 <= stop - last_packet_s <= 0.300


def test_a_lossy_delayed_link_still_drives():
    # 30 % of the packets lost, the rest 5 ms late: 12 lost in a row (0.3^12, 5e-7) would be needed
    # to reach the 252 ms after which the link counts as lost.
    station = sitl.Station(loss=0.3, delay_us=5000, seed=1)
    s, log, driving, _ = drive(2.0, station=station)
    t = log["check_t_s"]
    assert driving[t > 0.5].all()


def test_replayed_packets_are_ignored():
    # From 1.0 s the station sends stop; the radio replays old projection packets (half of the
    # periods). The robot stays stopped.
    def stop_and_replay(s, st):
        st.replay, st.fixed_mode = 0.5, sitl.STOP
    station = sitl.Station(seed=3)
    s, log, driving, _ = drive(2.0, events=[(1.0, stop_and_replay)], station=station)
    t = log["check_t_s"]
    assert driving[(t > 0.5) & (t < 1.0)].all()
    assert not driving[t > 1.05].any()


def test_battery_sag_for_one_reading_rides_through_a_sustained_one_stops():
    # One reading of 12 V at 1.0 s moves the average by 0.12 V: no stop. 19 V from 2.0 s: the
    # average (1 s) falls from 22.2 V below 20 V after about 1.1 s (README, Safety).
    def battery_v(t_s):
        return 12.0 if 1.0 <= t_s < 1.012 else 19.0 if t_s >= 2.0 else 22.2
    s, log, driving, _ = drive(4.0, battery_v=battery_v)
    t = log["check_t_s"]
    assert driving[(t > 0.5) & (t < 2.0)].all()
    stop = first(t, ~driving, 2.0)
    assert 2.0 + 0.9 < stop < 2.0 + 1.5 and not driving[t > stop].any()


def test_an_overrunning_iteration_is_resynchronised_and_counted():
    # One I2C transfer at 1.0 s takes 20 ms more (the BNO stretching the clock): that step
    # overruns; the next starts late, is counted, and the schedule restarts from it.
    def stretch(s, _):
        s.set("stretch_us", 20_000)
        s.set("stretch_at_us", s.now_us())
    s, log, driving, station = drive(2.0, events=[(1.0, stretch)])
    t = log["check_t_s"]
    assert station.heard[-1][1]["overruns"] == 1
    assert driving[(t > 1.1) & (t < 2.0)].all()


def test_a_hung_loop_coasts_by_the_module_timeout_and_the_watchdog_restarts():
    # At 1.0 s the IMU driver never returns. The module hears nothing and coasts after its 0.1 s
    # (set and read back at boot); the task watchdog (200 ms) restarts the ESP32, whose setup()
    # runs again from fresh state and drives once the link has the new nonce.
    s, log, driving, _ = drive(3.0, events=[(1.0, lambda s, _: s.set("hang_at_us", s.now_us()))])
    t = log["check_t_s"]
    stop = first(t, ~driving, 1.0)
    assert stop <= 1.0 + 0.012 + 0.1 + 0.003
    assert s.stat("module_timeouts") == 1
    assert s.boots == 2 and "task watchdog" in s.panics[0][1]
    assert 1.19 < s.panics[0][0] * 1e-6 - log["start_us"] * 1e-6 < 1.25
    assert "rock: restarted by the task watchdog" in log["serial"]
    assert driving[t > 2.5].all()


def test_a_module_reset_keeps_the_saved_timeout_guarding_the_motor():
    # The module resets at 1.0 s (it forgets what was not saved) and the loop hangs 20 ms later,
    # before the next once-a-second resend: the timeout saved at boot still coasts the motor
    # within its 0.1 s of the last command (unsaved, the module would drive on).
    def reset_then_hang(s, _):
        s.set("motor_reset", 1)
        s.set("hang_at_us", s.now_us() + 20_000)
    s, log, driving, _ = drive(1.5, events=[(1.0, reset_then_hang)])
    t = log["check_t_s"]
    assert s.stat("module_timeout_s") == pytest.approx(0.1)
    assert driving[(t > 1.0) & (t < 1.02)].any()               # it drove again after the reset
    assert first(t, ~driving, 1.02) <= 1.02 + 0.012 + 0.1 + 0.003


@pytest.mark.slow
def test_a_stalled_robot_kicks_and_laps_in_the_loop():
    # Seed 7 in projection mode: rock.ino built without recovery (ROCK_RECOVERY 0) comes to rest
    # short of a lap on this machine's kernels (its lap is chaotic: on other kernels it may not).
    from examples import firmware_loop
    without = firmware_loop.run("projection", seed=7, time_limit_s=60.0, recovery=False)
    assert without["stall_kicks"] == 0
    if without["completed"]:
        pytest.skip("seed 7 laps without recovery on these kernels: no stall to recover from")
    with_recovery = firmware_loop.run("projection", seed=7, time_limit_s=60.0)
    assert with_recovery["completed"], with_recovery["serial"][-500:]
    assert with_recovery["stall_kicks"] >= 1                 # recovery is what lapped
