"""The firmware in the loop: firmware/rock/rock.ino itself, compiled on the host with g++ against
the stand-ins of firmware/sitl/include, steering the simulated robot (rock.RockEnv).

    python -c "from firmware import sitl; s = sitl.Sitl(); s.boot(); s.run_until(2e6); \
print(s.serial())"

The sketch runs as a coroutine in world.cpp on virtual time: each call it makes costs its entry of
firmware.FIRMWARE_BUDGET_US. The world keeps what outlives a reboot (motor module, BNO085, radio);
each boot loads a fresh copy of the sketch; inference runs in the host's TFLite Micro.
"""
import ctypes
import hashlib
import itertools
import os
import shutil
import subprocess
import tempfile

import numpy as np

import firmware
import robot

SITL_DIR = os.path.dirname(os.path.abspath(__file__))
FIRMWARE = os.path.dirname(SITL_DIR)
CORE = os.path.join(FIRMWARE, "libraries", "rock_core", "src")
STATION_MAC = "24:6F:28:00:00:01"
"""The station the world's radio speaks as (world.cpp); the SITL build pairs the sketch with it."""
STOP, PROJECTION, POLICY, JUMP = 0, 1, 2, 3
SENSORS = ("quat_w", "quat_x", "quat_y", "quat_z", "gyro_u", "gyro_v", "gyro_w", "motor_angle",
           "motor_velocity")
"""The columns of Sitl.set_world's reading and of cosimulate's log["sensors"]."""
_ACTIVE, _BOOTS, _HANDLES, _ARENAS = [], itertools.count(), set(), {}


def _sources():
    files = [os.path.join(FIRMWARE, "rock", name) for name in ("rock.ino", "model_data.cc",
                                                              "model_data.h")]
    files += [os.path.join(CORE, name) for name in ("rock_core.h", "rock_config.h")]
    for folder, _, names in os.walk(SITL_DIR):
        files += [os.path.join(folder, n) for n in sorted(names)
                  if n.endswith((".h", ".hpp", ".cpp"))]
    return sorted(files)


def build(out_dir=None, recovery=True) -> dict:
    """Compiles world.so and sketch.so (rock.ino as committed; recovery False: ROCK_RECOVERY 0) with
    g++ into out_dir (default: a temporary folder named by the sources' hash), the sketch paired
    with STATION_MAC."""
    if shutil.which("g++") is None:
        raise RuntimeError("sitl.build needs g++ on the PATH")
    digest = hashlib.sha256(b"".join(open(f, "rb").read() for f in _sources())).hexdigest()[:12]
    out_dir = out_dir or os.path.join(tempfile.gettempdir(), f"rock-sitl-{digest}")
    paths = {"world": os.path.join(out_dir, "world.so"),
             "sketch": os.path.join(out_dir, "sketch.so" if recovery else "sketch_0.so")}
    if all(os.path.exists(p) for p in paths.values()):  # reused while the sources are unchanged
        return paths
    os.makedirs(out_dir, exist_ok=True)
    shutil.copy(os.path.join(CORE, "rock_core.h"), out_dir)  # its #include finds the patched config
    mac = ", ".join(f"0x{b:02X}" for b in firmware.parse_mac(STATION_MAC))
    config = open(os.path.join(CORE, "rock_config.h")).read().split("\n")
    config = [f"static const uint8_t ROCK_STATION_MAC[6] = {{{mac}}};" if line.startswith(
              "static const uint8_t ROCK_STATION_MAC") else line for line in config]
    with open(os.path.join(out_dir, "rock_config.h"), "w") as f:
        f.write("\n".join(config))
    with open(os.path.join(out_dir, "rock_secrets.h"), "w") as f:  # of random keys
        f.write(firmware.secrets_file("24:6F:28:00:00:02"))
    flags = ["g++", "-std=c++17", "-O1", "-fPIC", "-shared", "-Wall", "-Wextra",
             "-Wno-unused-parameter"]
    if not os.path.exists(paths["world"]):  # one world for both sketches: it may be loaded
        subprocess.run(flags + [os.path.join(SITL_DIR, "world.cpp"), "-o", paths["world"]],
                       check=True)
    subprocess.run(flags + [f"-DROCK_RECOVERY={int(recovery)}", "-I",
                            os.path.join(SITL_DIR, "include"), "-I", out_dir, "-I",
                            os.path.join(FIRMWARE, "rock"), os.path.join(SITL_DIR, "sketch.cpp"),
                            os.path.join(FIRMWARE, "rock", "model_data.cc"), "-o",
                            paths["sketch"]], check=True)
    return paths


class Sitl:
    """The world and the sketch in it; set() takes world.cpp's sitl_set settings: imu_present,
    imu_quantize, imu_anchor_us, imu_nack_from_us / _until_us, imu_stall_from_us / _until_us,
    imu_reset_at_us, stretch_at_us with stretch_us, hang_at_us, motor_latency_us, motor_reset,
    uart_config_ignored (the receiver keeps the driver's defaults, as a sketch that never set its
    FIFO threshold), module_saved_timeout_s (what the module's flash holds at power-on),
    serial_host_stalled (a USB host attached but not reading), serial_timeout_ignored (USB writes
    wait HWCDC's 100 ms, as by a sketch that never set it), imu_lose_prodid (begin_I2C's
    product-ID replies lost: each hangs it), fail:<call> (Wire.begin, WiFi.mode, esp_now_init,
    esp_now_send, esp_task_wdt, model_version fail as their libraries report), arena_extra_bytes
    (what AllocateTensors needs beyond the model's measured arena, set at each boot),
    clock_offset_us (micros() at boot: 2**32 less a few seconds puts its wrap into the run),
    sda_stuck (a slave holds SDA low until SCL is clocked 9 times with Wire ended),
    imu_nack_on_enable_us (the next report enable, after its probe, is NACKed this long)."""

    def __init__(self, budget=None, build_dir=None, recovery=True):
        import deploy
        self.paths = build(build_dir, recovery)
        _ACTIVE[:] = [self]                 # the world is one per process: the newest owns it
        self.world = ctypes.CDLL(self.paths["world"], mode=ctypes.RTLD_GLOBAL)
        w = self.world
        for name, restype in [("sitl_now", ctypes.c_uint64), ("sitl_first_loop", ctypes.c_uint64),
                              ("sitl_loops", ctypes.c_uint64), ("sitl_text", ctypes.c_char_p),
                              ("sitl_cost_name", ctypes.c_char_p),
                              ("sitl_infer_model", ctypes.c_void_p),
                              ("sitl_infer_input", ctypes.POINTER(ctypes.c_int8)),
                              ("sitl_module_timeout_s", ctypes.c_float)]:
            getattr(w, name).restype = restype
        w.sitl_run_until.argtypes = [ctypes.c_uint64]
        w.sitl_set.argtypes = [ctypes.c_char_p, ctypes.c_double]
        w.sitl_radio_deliver.argtypes = [ctypes.c_char_p, ctypes.c_int, ctypes.c_uint64]
        w.sitl_set_world.argtypes = [ctypes.POINTER(ctypes.c_float)] * 2 + [ctypes.c_float] * 3
        w.sitl_infer_output.argtypes = [ctypes.c_int8]
        w.sitl_power_on()
        budget = dict(firmware.FIRMWARE_BUDGET_US if budget is None else budget)
        names = []
        while (name := w.sitl_cost_name(len(names))) is not None:
            names.append(name.decode())
        if set(names) != set(budget):
            raise ValueError(f"the budget has {sorted(budget)}; world.h costs {sorted(names)}")
        for k, name in enumerate(names):
            w.sitl_set_cost(k, int(budget[name]))
        self.models, self.int8 = {}, deploy.Int8Policy  # TFLM: the microcontroller's kernels
        self.boots, self.panics, self.text, self.inferences = 0, [], "", []

    def set(self, name, value):  # times in world microseconds, -1 is never
        if not self.world.sitl_set(name.encode(), float(value)):
            raise ValueError(f"unknown SITL setting {name!r} (see Sitl's docstring)")

    def boot(self):
        """Loads a fresh copy of the sketch and starts it: setup() runs at the next run_until."""
        copy = os.path.join(os.path.dirname(self.paths["sketch"]),  # dlopen reuses a name's state
                            f"boot-{os.getpid()}-{next(_BOOTS)}.so")
        shutil.copy(self.paths["sketch"], copy)
        self.sketch = ctypes.CDLL(copy)
        os.remove(copy)                     # loaded: the file is no longer needed
        if self.sketch._handle in _HANDLES:
            raise RuntimeError(f"{copy} was loaded before: the sketch would not start afresh")
        _HANDLES.add(self.sketch._handle)
        self.model_len = ctypes.c_uint.in_dll(self.sketch, "g_rock_model_len").value
        start = ctypes.addressof(ctypes.c_ubyte.in_dll(self.sketch, "g_rock_model"))
        model = ctypes.string_at(start, self.model_len)
        if model not in _ARENAS:   # what AllocateTensors needs: this host's TFLM's measurement
            import deploy
            _ARENAS[model] = deploy.arena_bytes(model)
        self.set("arena_needed_bytes", _ARENAS[model])
        self.world.sitl_boot(self.sketch.sitl_setup, self.sketch.sitl_loop)
        self.boots += 1

    def now_us(self) -> int:
        return self.world.sitl_now()

    def run_until(self, t_us) -> str:
        """Runs the sketch to world time t_us, serving inferences; "setup" after setup(), or ""."""
        while True:
            status = self.world.sitl_run_until(int(t_us))
            if status == 1:
                self._infer()
            elif status == 2:  # a panic reboots the sketch, as on the chip
                self.panics.append((self.now_us(), self.world.sitl_text(b"panic").decode()))
                self.text += self.serial()
                self.boot()
            elif status == 3:  # once, just after setup() returns: to line up the physics
                return "setup"
            else:
                return ""

    def _infer(self):
        address = self.world.sitl_infer_model()
        model_bytes = ctypes.string_at(address, self.model_len)
        if model_bytes not in self.models:
            self.models[model_bytes] = self.int8(model_bytes)
        q = np.ctypeslib.as_array(self.world.sitl_infer_input(), (robot.OBS_SIZE,)).copy()
        output = self.models[model_bytes].invoke(q)
        self.world.sitl_infer_output(output)
        self.inferences.append((self.now_us(), q, output))

    def serial(self) -> str:
        """The sketch's serial output since last asked (and before any reboot)."""
        text = self.text + self.world.sitl_text(b"serial").decode()
        self.text = ""
        return text

    def set_world(self, state, battery_v) -> np.ndarray:
        """Sets sensor truth from a robot.State; returns the reading (float32, SENSORS' order)."""
        x, y, z, w = state.quat  # PyBullet's order
        gyro_body = robot.rotation_matrix(state.quat).T @ np.asarray(state.angular)  # world -> body
        sensors = np.array([w, x, y, z, *gyro_body, state.motor_angle, state.motor_velocity],
                           dtype=np.float32)
        values = [float(v) for v in sensors]
        self.world.sitl_set_world((ctypes.c_float * 4)(*values[:4]),
                                  (ctypes.c_float * 3)(*values[4:7]), values[7], values[8],
                                  battery_v)
        return sensors

    def motor(self):
        """The module's output now: volts while it drives, None while it coasts."""
        volts = ctypes.c_float()
        return volts.value if self.world.sitl_motor(ctypes.byref(volts)) else None

    def deliver(self, packet: bytes, at_us):
        self.world.sitl_radio_deliver(packet, len(packet), int(at_us))

    def telemetry(self) -> list:
        """The telemetry since last asked, as (time_us, rock_core's RockTelemetry as a dict)."""
        out, buffer, at = [], ctypes.create_string_buffer(64), ctypes.c_uint64()
        while (n := self.world.sitl_radio_take(buffer, 64, ctypes.byref(at))) > 0:
            out.append((at.value, parse_telemetry(buffer.raw[:n])))
        return out

    def stat(self, name):
        return {"module_timeouts": self.world.sitl_module_timeouts,
                "module_saves": self.world.sitl_module_saves,
                "module_timeout_s": self.world.sitl_module_timeout_s,
                "loops": self.world.sitl_loops, "boots": self.world.sitl_boots}[name]()


def crc8(data) -> int:
    """CRC-8/SMBUS (poly 0x07), rock_core.h's rock_crc8."""
    crc = 0
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x07) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc


def pack_command(mode, stick, nonce, sequence) -> bytes:
    """The station's version 2 command packet (rock_core.h, rock_pack_command): 17 bytes."""
    sx, sy = (int(round(float(np.clip(v, -1, 1)) * 32767)) for v in stick)  # robot refuses > full
    body = (b"RK\x02" + bytes([mode]) + sx.to_bytes(2, "little", signed=True)
            + sy.to_bytes(2, "little", signed=True) + (nonce % 2**32).to_bytes(4, "little")
            + (sequence % 2**32).to_bytes(4, "little"))
    return body + bytes([crc8(body)])


def parse_telemetry(data: bytes) -> dict:
    """rock_core.h's RockTelemetry (version 4: 34 bytes, packed, little-endian)."""
    if len(data) != 34 or data[:3] != b"TK\x04":
        raise ValueError(f"telemetry of {len(data)} bytes starting {data[:3]!r}: expected 34, TK 4")
    f = np.frombuffer(data[9:21], "<f4")
    u = np.frombuffer(data[21:31], "<u2")
    return {"mode": data[3], "flags": data[4], "nonce": int.from_bytes(data[5:9], "little"),
            "battery_v": float(f[0]), "action": float(f[1]), "motor_velocity": float(f[2]),
            "sense_us": int(u[0]), "loop_us": int(u[1]), "inference_us": int(u[2]),
            "overruns": int(u[3]), "stall_kicks": int(u[4]), "stall_gave_up": bool(data[31]),
            "motor_missed": int.from_bytes(data[32:34], "little")}


class Station:
    """The handheld station as station.ino behaves: every period_ms a command (mode, stick) with the
    nonce last heard and a rising sequence, lost with probability loss, delayed by delay_us, an old
    one replayed with probability replay. silent stops sending; fixed_mode, if set, beats mode."""

    def __init__(self, period_ms=20, loss=0.0, delay_us=1000, replay=0.0, seed=0):
        self.period_us, self.loss, self.delay_us = period_ms * 1000, loss, delay_us
        self.replay, self.rng = replay, np.random.default_rng(seed)
        self.nonce, self.sequence, self.next_us, self.sent = 0, 0, 0, []
        self.mode, self.stick, self.silent, self.fixed_mode = STOP, (1.0, 0.0), False, None
        self.last_delivery_us, self.heard = None, []     # heard: (time_us, telemetry) packets
        self.deliveries = []  # (time_us, packet) as delivered

    def tick(self, sitl: Sitl, now_us):
        for at, fields in sitl.telemetry():
            self.nonce = fields["nonce"]
            self.heard.append((at, fields))
        while self.next_us <= now_us:
            if not self.silent:
                self.sequence += 1
                mode = self.mode if self.fixed_mode is None else self.fixed_mode
                packet = pack_command(mode, self.stick, self.nonce, self.sequence)
                self.sent.append(packet)
                if self.rng.random() >= self.loss:
                    self.last_delivery_us = self.next_us + self.delay_us
                    self._deliver(sitl, packet, self.last_delivery_us)
                if len(self.sent) > 10 and self.rng.random() < self.replay:
                    old = self.sent[int(self.rng.integers(0, len(self.sent) - 5))]
                    self._deliver(sitl, old, self.next_us + self.delay_us)
            self.next_us += self.period_us

    def _deliver(self, sitl, packet, at_us):
        sitl.deliver(packet, at_us)
        self.deliveries.append((at_us, packet))


def cosimulate(env, sitl: Sitl, station: Station, seconds, operator=None, battery_v=None,
               hold=True, events=(), until=None) -> dict:
    """Boots the sketch and runs it against env (reset already) for seconds of world time after
    setup() returns (t_s = 0). operator(position_xy, t_s) -> (mode, stick) or None is the person at
    the station, battery_v(t_s) the pack's voltage; events (t_s, function(sitl, station)) run once
    at t_s; hold keeps the robot still until the module first drives; until(t_s, state) -> True ends
    early. Returns per physics step check_t_s, volts (NaN coasting), sensors (SENSORS), after the
    release t_s and position; and serial, start_us."""
    battery_v = battery_v or (lambda t_s: 22.2)  # volts
    dt_us = int(round(env.params.physics_dt_s * 1e6))
    period_us = int(round(env.params.control_period_s * 1e6))
    sitl.boot()
    state = env.state()
    sitl.set_world(state, battery_v(0.0))
    while sitl.run_until(sitl.now_us() + 1000) != "setup":
        station.tick(sitl, sitl.now_us())
    start = sitl.now_us()  # start_us: the world time of t_s = 0
    sitl.set("imu_anchor_us", start)        # reports on the steps' grid, as the simulator sees
    pending = sorted(events, key=lambda e: e[0])
    held, released, k = [], not hold, 0
    log = {"check_t_s": [], "volts": [], "sensors": [], "t_s": [], "position": []}
    while k * dt_us < seconds * 1e6:
        t_k, t_s = start + k * dt_us, k * dt_us * 1e-6
        while pending and pending[0][0] <= t_s:
            pending.pop(0)[1](sitl, station)
        if operator is not None:
            command = operator(np.asarray(state.position[:2]), t_s)
            if command is not None:
                station.mode, station.stick = command
        station.tick(sitl, t_k)
        log["sensors"].append(sitl.set_world(state, battery_v(t_s)))  # the step's start state
        sitl.run_until(t_k + dt_us // 2)  # half a step on; the module's output then drives the step
        volts = sitl.motor()
        log["check_t_s"].append(t_s)
        log["volts"].append(np.nan if volts is None else volts)
        k += 1
        if not released:
            held.append((t_k, volts))
            if volts is None:
                continue
            step_start = start + ((t_k - start) // period_us) * period_us
            replay = [(t, v) for t, v in held if t >= step_start]   # the step that first drove
            released = True
        else:
            replay = [(t_k, volts)]
        for t, v in replay:
            torque = (lambda w: 0.0) if v is None else \
                (lambda w, v=v: robot.volts_torque(env.params, v, w))
            env.drive(torque, 1)
            state = env.state()
            log["t_s"].append((t - start) * 1e-6)
            log["position"].append(np.array(state.position))
        if until is not None and until(t_s, state):
            break
    log = {key: np.array(value) for key, value in log.items()}
    log["serial"], log["start_us"] = sitl.serial(), start
    return log
