"""The firmware's safety rules (rock_core.h, compiled with the host's g++ through
tests/firmware_safety_harness.cpp) played along a timeline: the radio watchdog, stale sensors, the
battery filter and hysteresis, replayed packets, the jump abort and the step schedule. Every number
expected here is derived in a comment from the constants the firmware is reasoned with."""
import math
import os
import re
import shutil
import subprocess

import pytest

from firmware.sitl import crc8   # the CRC-8 (poly 0x07) written once, in Python

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..")
CORE = os.path.join(ROOT, "firmware", "libraries", "rock_core", "src")
STOP, PROJECTION, POLICY, JUMP = 0, 1, 2, 3
RADIO_LOST, LOW_BATTERY, JUMPING, IMU_STALE, MOTOR_STALE, POLICY_FAILED, BATTERY_UNKNOWN = \
    0x01, 0x02, 0x04, 0x08, 0x10, 0x20, 0x40
PERIOD_MS = 12
SILENT = ("imu", "motor", "policy", "battery_init")   # harness commands that print nothing


@pytest.fixture(scope="module")
def harness(tmp_path_factory):
    if shutil.which("g++") is None:
        pytest.skip("g++ is not installed")
    binary = str(tmp_path_factory.mktemp("safety") / "harness")
    source = os.path.join(ROOT, "tests", "firmware_safety_harness.cpp")
    command = ["g++", "-std=c++17", "-O2", "-Wall", "-Werror", "-I", CORE, source, "-o", binary]
    subprocess.run(command, check=True)

    def run(lines):
        out = subprocess.run([binary], input="\n".join(lines) + "\n", capture_output=True,
                             text=True, check=True)
        return out.stdout.splitlines()
    return run


@pytest.fixture(scope="module")
def consts(harness):
    names = ["radio_timeout_ms", "link_lost_ms", "imu_stale_ms", "motor_stale_ms", "cutoff_v",
             "resume_v", "filter_s", "battery_stale_ms", "period_us", "slack_us", "motor_timeout_s",
             "imu_period_us", "telemetry_bytes", "packet_bytes"]
    return dict(zip(names, (float(v) for v in harness(["consts"])[0].split())))


def stick_bytes(sx, sy):
    return b"".join(int(round(v * 32767)).to_bytes(2, "little", signed=True) for v in (sx, sy))


def pack(mode, sx, sy, nonce, seq):
    """Version 2 as rock_core.h documents it, written independently of rock_pack_command."""
    body = b"RK\x02" + bytes([mode]) + stick_bytes(sx, sy) \
        + (nonce % 2**32).to_bytes(4, "little") + (seq % 2**32).to_bytes(4, "little")
    return (body + bytes([crc8(body)])).hex()


def pack_v1(mode, sx, sy, seq):
    body = b"RK\x01" + bytes([mode]) + stick_bytes(sx, sy) + bytes([seq])
    return (body + bytes([crc8(body)])).hex()


def healthy(now_ms):
    """The inputs of a robot whose IMU, motor module and battery (22 V) are all well at now_ms."""
    return [f"imu {now_ms}", f"motor {now_ms}", f"battery {now_ms} 1 22.0"]


def step_lines(now_ms, commanded, random_nonce=1000):
    """One control step as loop() runs it: the link check, then the decision."""
    return [f"link {now_ms} {random_nonce}", f"step {now_ms} {commanded} 0 0"]


def steps_of(harness, lines):
    """(time, [mode, flags, phase, volts, coast]) for every step line, in order."""
    talking = [line for line in lines if line.split()[0] not in SILENT]
    out = harness(lines)
    assert len(talking) == len(out)
    return [(int(line.split()[1]), [float(v) for v in row.split()])
            for line, row in zip(talking, out) if line.startswith("step")]


def test_constants_the_reasoning_rests_on(consts):
    # Lost after 300 - 4 x 12 = 252 ms: the step that notices starts at most 12 ms later (264) and
    # sends coast within its own 12 ms (276), 24 ms inside the promise of ROCK_RADIO_TIMEOUT_MS.
    assert consts["link_lost_ms"] == consts["radio_timeout_ms"] - 4 * consts["period_us"] / 1000
    assert consts["link_lost_ms"] == 252
    assert consts["motor_timeout_s"] * 1000 < consts["radio_timeout_ms"]   # the module's own guard
    assert consts["cutoff_v"] < consts["resume_v"]
    assert consts["imu_period_us"] * 3 == consts["period_us"]              # 3 reports per step
    assert consts["telemetry_bytes"] == 34 and consts["packet_bytes"] == 17


def test_link_lost_coasts_within_300_ms(harness, consts):
    # The station sends a projection command every 20 ms until t = 1000 ms, then goes silent; the
    # robot steps every 12 ms from t = 6. The last packet (t = 1000) is the reference.
    events = [(t, 0, f"packet {t} {pack(PROJECTION, 0, 1, 77, t // 20)}")
              for t in range(0, 1001, 20)]
    for t in range(6, 1600, PERIOD_MS):
        events += [(t, 1, line) for line in healthy(t) + step_lines(t, PROJECTION)]
    lines = ["link_start 77"] + [line for _, _, line in sorted(events, key=lambda e: e[:2])]
    steps = steps_of(harness, lines)
    last, lost_ms = 1000, consts["link_lost_ms"]
    assert all(s[0] == PROJECTION for t, s in steps if 20 <= t < last + lost_ms)
    first_stop = min(t for t, s in steps if t > last and s[0] == STOP)
    assert lost_ms <= first_stop - last <= lost_ms + PERIOD_MS                  # 1254: 254 ms
    assert first_stop + PERIOD_MS + 1 <= last + consts["radio_timeout_ms"]    # + 1 ms of UART
    assert all(s[0] == STOP and int(s[1]) & RADIO_LOST for t, s in steps if t >= first_stop)


def test_a_lost_link_gets_a_new_nonce_and_old_packets_stay_refused(harness):
    lines = ["link_start 77", f"packet 0 {pack(PROJECTION, 0, 1, 77, 5)}", "link 100 1234",
             "link 300 1234",                                       # 300 > 252: lost, renewed
             f"packet 310 {pack(PROJECTION, 0, 1, 77, 6)}",          # the old nonce: refused
             f"packet 320 {pack(PROJECTION, 0, 1, 1234, 0)}",        # the new one, from 0: obeyed
             "link 330 999"]
    assert harness(lines)[1:] == ["1 1", "1 0 77", "0 1 1234", "1 0", "1 1", "1 0 1234"]


def test_replayed_old_and_foreign_packets_are_ignored(harness):
    lines = ["link_start 5",
             f"packet 0 {pack(POLICY, 1, 0, 5, 10)}",        # obeyed
             f"packet 1 {pack(POLICY, 1, 0, 5, 10)}",        # the same packet replayed
             f"packet 2 {pack(POLICY, 1, 0, 5, 9)}",         # an older one
             f"packet 3 {pack(POLICY, 1, 0, 5, 11)}",        # the next one: obeyed
             f"packet 4 {pack(POLICY, 1, 0, 6, 12)}",        # another nonce (another boot or link)
             f"packet 5 {pack_v1(POLICY, 1, 0, 200)}",       # an old station: parsed, never obeyed
             f"packet 6 {pack(POLICY, 0, 0, 5, 13)}",        # a centred stick: obeyed (action 0)
             f"packet 7 {pack(POLICY, 1, 1, 5, 14)}",        # a stick longer than full: malformed
             f"packet 8 {pack(POLICY, 0, 1, 5, 14)}"]        # its sequence, well formed: obeyed
    assert harness(lines)[1:] == ["1 1", "1 0", "1 0", "1 1", "1 0", "1 0", "1 1", "0 0", "1 1"]


def test_sequence_numbers_wrap_around(harness):
    # Serial-number arithmetic: 0xFFFFFFFF -> 2 is 3 ahead (new); 2 -> 0xFFFFFFFE is 4 behind (old).
    sequences = [0xFFFFFFF0, 0xFFFFFFFF, 2, 0xFFFFFFFE, 3]
    lines = ["link_start 9"]
    lines += [f"packet {k} {pack(STOP, 0, 1, 9, s)}" for k, s in enumerate(sequences)]
    assert harness(lines)[1:] == ["1 1", "1 1", "1 1", "1 0", "1 1"]


def test_a_restarted_station_is_obeyed_only_after_the_robot_stopped(harness):
    # The station reboots after its packet at t = 480 and is back at t = 600 with sequence 0,
    # already knowing the nonce from telemetry: refused (0 is behind 24). The robot declares it lost
    # at 480 + 252 = 732, draws a new nonce, and the station's packets with it are obeyed.
    lines = ["link_start 21"]
    lines += [f"packet {t} {pack(PROJECTION, 0, 1, 21, t // 20)}" for t in range(0, 481, 20)]
    lines += [f"packet 600 {pack(PROJECTION, 0, 1, 21, 0)}", "link 700 21", "link 732 4242",
              "link 744 4242", f"packet 800 {pack(PROJECTION, 0, 1, 4242, 1)}", "link 804 5"]
    out = harness(lines)[-6:]
    assert out[0] == "1 0"                                   # the restarted station, refused
    assert out[1] == "1 0 21"                                # 700 - 480 = 220 < 252: alive
    assert out[2] == "0 1 4242"                              # 732 - 480 = 252: lost, renewed
    assert out[3] == "0 0 4242"                              # renewed once per loss
    assert out[4] == "1 1" and out[5] == "1 0 4242"


def test_packet_layout_matches_the_documented_one(harness):
    for args in [(PROJECTION, 0.6, -0.8, 7, 123456), (JUMP, 0, 1, 2**32 - 1, 2**31)]:
        assert harness(["pack " + " ".join(str(a) for a in args)])[0] == pack(*args)
    valid = bytes.fromhex(pack(POLICY, 0.6, -0.8, 7, 3))
    corrupted = [valid[:-1], valid + b"x"]
    for i in range(len(valid)):                     # CRC-8 catches every change of one byte
        for flip in (0x01, 0x80, 0xFF):
            bad = bytearray(valid)
            bad[i] ^= flip
            corrupted.append(bytes(bad))
    lines = ["link_start 7"] + [f"packet 0 {p.hex()}" for p in corrupted]
    assert all(row == "0 0" for row in harness(lines)[1:])


def test_stale_imu_or_motor_stops_the_motor(harness, consts):
    # Every input arrives each step until one of them (IMU, then motor module) stops after t = 500;
    # its last sample is the step at 498 ms, so the motor must stop 24 (IMU) or 36 ms (motor) later.
    for sensor, stale_ms, flag in (("imu", consts["imu_stale_ms"], IMU_STALE),
                                   ("motor", consts["motor_stale_ms"], MOTOR_STALE)):
        last = 498
        lines = ["link_start 3"]
        for t in range(6, 800, PERIOD_MS):
            lines += [f"packet {t - 1} {pack(PROJECTION, 0, 1, 3, t)}", f"battery {t} 1 22.0"]
            lines += [f"{s} {t}" for s in ("imu", "motor") if s != sensor or t <= last]
            lines += step_lines(t, PROJECTION)
        steps = steps_of(harness, lines)
        first_stop = min(t for t, s in steps if s[0] == STOP)
        assert first_stop - last == stale_ms, sensor        # the first step at that age
        assert all(s[0] == PROJECTION for t, s in steps if t < first_stop)
        assert all(int(s[1]) & flag for t, s in steps if t >= first_stop)


def alpha(dt_s, tau_s):
    """The filter's weight of one sample dt_s after the previous one (rock_battery_update)."""
    return dt_s / (tau_s + dt_s)


def battery_rows(harness, lines):
    return [row.split() for row in harness(lines)]


def test_battery_filter_rides_out_a_sag_and_cuts_a_sustained_one(harness, consts):
    a = alpha(PERIOD_MS / 1000, consts["filter_s"])          # 0.012 / 1.012 = 0.01186 per step
    volts = [22.0] * 100 + [12.0] + [18.0] * 30              # one reading at 12 V, a jump sag
    out = battery_rows(harness, ["battery_init"] + [f"battery {k * PERIOD_MS} 1 {v}"
                                                    for k, v in enumerate(volts)])
    assert out[0] == ["22", "0", "1"]                        # seeded by the first reading
    after_one = 22 - 10 * a                                  # 22 - a (22 - 12) = 21.88 V
    assert float(out[100][0]) == pytest.approx(after_one, abs=1e-4) and out[100][1] == "0"
    # 360 ms at 18 V from 21.88: 18 + 3.88 (1 - a)^30 = 20.72 V, still above the 20 V cutoff
    after_sag = 18 + (after_one - 18) * (1 - a) ** 30
    assert float(out[-1][0]) == pytest.approx(after_sag, abs=1e-3)
    assert after_sag > consts["cutoff_v"]
    assert all(row[1] == "0" for row in out)

    volts = [22.0] * 10 + [19.0] * 390
    out = battery_rows(harness, ["battery_init"] + [f"battery {k * PERIOD_MS} 1 {v}"
                                                    for k, v in enumerate(volts)])
    first_low = next(k for k, row in enumerate(out) if row[1] == "1")
    # sustained 19 V from 22: 19 + 3 (1 - a)^n < 20 once n > ln 3 / -ln(1 - a) = 92.1, so the
    # 93rd sample at 19 V (1.1 s) cuts; sample 10 is the first at 19 V
    assert first_low - 9 == math.ceil(math.log(3) / -math.log(1 - a)) == 93


def test_failed_or_implausible_readings_are_not_zero_volts(harness, consts):
    lines = ["battery_init", "battery 0 1 22.0"]
    lines += [f"battery {t} 0 0.0" for t in range(12, 996, 12)]      # no replies for 984 ms
    lines += ["battery 996 1 0.0", "battery 997 1 40.0", "battery 1010 0 0.0"]
    out = battery_rows(harness, lines)
    assert all(row == ["22", "0", "1"] for row in out[:-1])           # unchanged, still known
    assert out[-1] == ["22", "0", "0"]     # 1010 ms > ROCK_BATTERY_STALE_MS without a sample
    lines = ["link_start 4", f"packet 0 {pack(PROJECTION, 0, 1, 4, 1)}", "imu 1010", "motor 1010",
             "battery 0 1 22.0", "step 1010 1 0 0"]
    mode, flags = (int(v) for v in harness(lines)[-1].split()[:2])
    assert mode == STOP and flags & BATTERY_UNKNOWN and not flags & LOW_BATTERY


def test_battery_hysteresis_resumes_only_above_the_upper_threshold(harness, consts):
    a = alpha(PERIOD_MS / 1000, consts["filter_s"])
    volts = [19.5] + [20.8] * 1000 + [21.5] * 100             # boots low, 12 s at 20.8, then 21.5
    out = battery_rows(harness, ["battery_init"] + [f"battery {k * PERIOD_MS} 1 {v}"
                                                    for k, v in enumerate(volts)])
    assert all(row[1] == "1" for row in out[:1001])           # 20.8 V, above 20, never resumes
    assert float(out[1000][0]) == pytest.approx(20.8, abs=1e-3)
    first_ok = next(k for k, row in enumerate(out) if row[1] == "0")
    # from 20.8 at 21.5 V: 21.5 - 0.7 (1 - a)^n > 21 once n > ln(0.7 / 0.5) / -ln(1 - a) = 28.2
    assert first_ok - 1000 == math.ceil(math.log(0.7 / 0.5) / -math.log(1 - a)) == 29
    assert float(out[first_ok][0]) > consts["resume_v"] > float(out[first_ok - 1][0])


def jump_lines(t, held, battery_v=22.0, packet_seq=None, angle=math.pi):
    """One step with the jump button held or not, the pendulum at angle and still."""
    lines = [f"imu {t}", f"motor {t}", f"battery {t} 1 {battery_v}"]
    if packet_seq is not None:
        lines.insert(0, f"packet {t - 1} {pack(JUMP if held else STOP, 0, 1, 8, packet_seq)}")
    return lines + [f"link {t} 99", f"step {t} {JUMP if held else STOP} {angle} 0"]


def test_a_momentary_sag_does_not_reset_the_jump(harness):
    # Held at the start angle and still: it spins at once (phase 2, 15 V) for 360 ms = 30 steps,
    # then is done (phase 3). One battery reading of 12 V comes at the 11th step of the spin.
    lines = ["link_start 8"]
    for k in range(40):
        lines += jump_lines(6 + 12 * k, True, 12.0 if k == 10 else 22.0, packet_seq=k + 1)
    steps = [s for _, s in steps_of(harness, lines)]
    assert [int(s[2]) for s in steps] == [2] * 30 + [3] * 10
    assert all(s[0] == JUMP and s[3] == 15 and s[4] == 0 for s in steps[:30])
    assert all(int(s[1]) & JUMPING for s in steps[:30]) and not int(steps[30][1]) & JUMPING


@pytest.mark.parametrize("sag_v, completes", [(17.0, True), (16.0, False)])
def test_a_spin_ends_on_a_sag_it_can_afford_and_stops_below_the_floor(harness, sag_v, completes):
    # A pack shown at 21.5 V, resting at 20.6 V for 2.4 s (the average 20.68 V), reads 17 V from
    # the spin's first step: the average crosses the 20 V cutoff 204 ms into the 360 ms spin. The
    # spin ends (30 steps at 15 V), coasts, and the cutoff stops the robot; at 16 V, under the
    # 16.5 V floor (ROCK_BATTERY_SPIN_FLOOR_V), the crossing (156 ms in) ends the spin at once.
    lines = ["link_start 8", "battery_init", "battery 0 1 21.5"]
    lines += [f"battery {12 * k} 1 20.6" for k in range(1, 200)]
    for k in range(40):
        lines += jump_lines(2400 + 12 * k, True, sag_v, packet_seq=k + 1)
    steps = [s for _, s in steps_of(harness, lines)]
    low = [bool(int(s[1]) & LOW_BATTERY) for s in steps]
    crossed = low.index(True)
    assert crossed == (17 if completes else 13)
    spun = sum(1 for s in steps if s[0] == JUMP and s[3] == 15 and s[4] == 0)
    assert steps[spun - 1][0] == JUMP and spun == (30 if completes else crossed)
    assert all(s[4] == 1 and int(s[2]) == 3 for s in steps[spun:])  # then coasting, done
    assert all(s[0] == STOP for s in steps[spun + 1:])              # and stopped


def test_an_interrupted_jump_does_not_start_again_by_itself(harness, consts):
    # Spinning from t = 6 ms (it would end at 6 + 360 = 366); the station's packets stop after
    # t = 53, so the link is lost at 53 + 252 = 305: the step at 306 aborts the spin (DONE, coast).
    # The link comes back (new nonce 99) with the button still held: no second jump; a release
    # re-arms it and the next press aims again.
    lines = ["link_start 8"]
    for k in range(40):
        t = 6 + 12 * k
        lines += jump_lines(t, True, packet_seq=k + 1 if t < 60 else None)
    for k in range(40, 60):
        t = 6 + 12 * k
        lines += [f"packet {t - 1} {pack(JUMP, 0, 1, 99, k)}"] + jump_lines(t, True)
    released = 6 + 12 * 60
    lines += [f"packet {released - 1} {pack(STOP, 0, 1, 99, 60)}"] + jump_lines(released, False)
    lines += [f"packet {released + 11} {pack(JUMP, 0, 1, 99, 61)}"]
    lines += jump_lines(released + 12, True, angle=0.0)
    steps = dict(steps_of(harness, lines))
    lost_at = 53 + consts["link_lost_ms"]
    assert all(int(s[2]) == 2 and s[4] == 0 for t, s in steps.items() if t < lost_at)
    assert all(int(s[2]) == 3 and s[4] == 1 for t, s in steps.items() if lost_at <= t < released)
    assert int(steps[released][2]) == 0                          # released: re-armed
    assert int(steps[released + 12][2]) == 1 and steps[released + 12][4] == 0   # pressed: aims


def test_a_policy_that_cannot_run_stops_only_the_policy_mode(harness):
    lines = ["link_start 2", "policy 0"]
    for k, mode in enumerate([POLICY, PROJECTION]):
        t = 10 + k
        lines += [f"packet {t} {pack(mode, 0, 1, 2, k + 1)}"] + healthy(t)
        lines.append(f"step {t} {mode} 0 0")
    (_, policy), (_, projection) = steps_of(harness, lines)
    assert policy[0] == STOP and int(policy[1]) & POLICY_FAILED
    assert projection[0] == PROJECTION


def run_loop(harness, durations_us, start_us=0):
    """loop() on a clock: wait for the next start, run a step of the given length; the schedule is
    the harness's. Returns (start_us, late_us, overruns) per step (start_us unwrapped)."""
    lines, result, t = [], [], start_us
    for duration in durations_us:
        lines.append(f"schedule {t % 2**32}")
        due, late, next_us, overruns = (int(v) for v in harness(lines)[-1].split())
        assert due == 1
        result.append((t, late, overruns))
        next_abs = t + (next_us - t) % 2**32                 # next_us is at most a period ahead
        t = max(t + duration, next_abs)                      # the busy wait in loop()
    return result


def test_an_overrun_resynchronises_without_catch_up_steps(harness, consts):
    period, slack = int(consts["period_us"]), int(consts["slack_us"])
    durations = [3000] * 5 + [30000] + [3000] * 5 + [12100] + [3000] * 3
    steps = run_loop(harness, durations)
    starts = [s for s, _, _ in steps]
    # 5 steps on the tick (0 to 48 ms), a 30 ms step from 60 ms: the next starts at its end, 90 ms,
    # 18 ms late: counted, and the schedule restarts from it (102, 114, ...), not 96, 108.
    assert starts[:7] == [0, 12000, 24000, 36000, 48000, 60000, 90000]
    assert starts[7:11] == [102000, 114000, 126000, 138000]
    assert steps[6][1:] == (18000, 1)
    # a step of 12.1 ms from 150 ms: the next is 100 us late, inside the 200 us slack, so it is not
    # an overrun and the phase is kept (the one after starts at 174 ms, not 174.1)
    assert starts[11:14] == [150000, 162100, 174000] and steps[12][1:] == (100, 1)
    assert min(b - a for a, b in zip(starts, starts[1:])) >= period - slack   # never back to back


def test_the_schedule_survives_the_microsecond_counter_wrapping(harness):
    steps = run_loop(harness, [3000] * 10, start_us=2**32 - 30000)
    assert [late for _, late, _ in steps] == [0] * 10 and steps[-1][2] == 0


def test_a_broadcast_mac_or_placeholder_key_is_refused(harness):
    macs = {"ffffffffffff": 0, "000000000000": 0, "01005e000001": 0, "246f28aabbcc": 1}
    keys = {"00" * 16: 1, "ff" * 16: 1, "00112233445566778899aabbccddeeff": 0}
    out = harness([f"mac {m}" for m in macs] + [f"key {k}" for k in keys])
    assert [int(v) for v in out] == list(macs.values()) + list(keys.values())


def test_the_committed_config_is_refused_until_paired(harness):
    # The repository's rock_config.h pairs with nobody: its station MAC must make the robot refuse.
    text = open(os.path.join(CORE, "rock_config.h")).read()
    mac = re.search(r"ROCK_STATION_MAC\[6\] = \{(.*)\};", text).group(1)
    hex_mac = "".join(f"{int(b, 16):02x}" for b in mac.split(","))
    if hex_mac != "ffffffffffff":
        pytest.skip("rock_config.h holds a real station MAC")
    assert harness([f"mac {hex_mac}"]) == ["0"]
