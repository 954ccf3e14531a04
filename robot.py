"""ROCK on paper, no simulator: its parameters, the motor model, the observation (paper Table 1),
the projection angle (eq. 1-2), the reward, the projection controller and the stall recovery.

    python -c "import robot; print(robot.projection_angle([0, 0, 0, 1], [1, 0]))"

Body frame (shell.py): z is the motor axis w, x is u, y is v; the motor angle q is the pendulum's
angle from u about w (it points along cos(q) u + sin(q) v). All pure functions: test by hand, paste
into a notebook, run on the firmware's inputs; rock.py builds it in PyBullet. A controller (trained
policy, int8 model) is any callable obs (45,) -> action (1,) in [-1, 1] with an optional reset().
"""
from dataclasses import dataclass, field
import math
from typing import NamedTuple

import numpy as np

import shell

ACTION_SCALE_RAD_S = 21.0
"""An action of 1 is a target motor velocity of 21 rad/s (paper, section II-B-2)."""

OBS_SPEC = (  # paper Table 1: one step's 15 values in this order, scaled then clipped to [-1, 1]
    ("last_action", 1.0), ("command_x", 1.0), ("command_y", 1.0),
    ("quat_w", 1.0), ("quat_x", 1.0), ("quat_y", 1.0), ("quat_z", 1.0),
    ("gyro_w_rad_s", 1 / 24), ("gyro_u_rad_s", 1 / 12), ("gyro_v_rad_s", 1 / 12),
    ("motor_velocity_rad_s", 1 / 37.5), ("sin_motor_angle", 1.0), ("cos_motor_angle", 1.0),
    ("sin_projection_angle", 1.0), ("cos_projection_angle", 1.0),
)
OBS_HISTORY = 3
"""Frames per observation, newest first: [frame(t), frame(t-1), frame(t-2)] (3 x 15 = 45)."""
OBS_SIZE = len(OBS_SPEC) * OBS_HISTORY
OBS_SCALES = np.array([scale for _, scale in OBS_SPEC])
OBS_INDEX = {name: i for i, (name, _) in enumerate(OBS_SPEC)}       # name -> column, newest frame

@dataclass
class RockParams:
    """Physical model. Defaults from the real robot's parts (docs/DESIGN.md)."""
    shape: shell.ShellParams = field(default_factory=shell.ShellParams)
    """Shape of the shell (the simulator collides with its convex hull; docs/DESIGN.md)."""
    collision_resolution: tuple = (24, 8)
    """(n_around, n_rings) of the coarser mesh whose hull the simulator collides with, for speed."""
    shell_wall_mass_kg: float = 0.172
    """The two printed half-shells (86 g each), spread over the wall."""
    core_mass_kg: float = 0.073
    """Motor stator (37 g) and six LiPo cells (36 g), lumped as a solid sphere at the centre."""
    core_radius_m: float = 0.025
    """Radius of that lumped sphere (only its inertia depends on it)."""
    pendulum_mass_kg: float = 0.1475
    """Arm 7 g, lead 139 g, cap 1.5 g."""
    pendulum_offset_m: float = 0.044
    """Pendulum centre of mass from the motor axis."""
    pendulum_radius_m: float = 0.015
    """The lead treated as a solid sphere of this radius for the pendulum's own inertia."""
    stall_torque_nm: float = 0.16
    """Motor torque at full voltage and zero speed."""
    no_load_speed_rad_s: float = 276.0
    """Motor speed at full voltage and zero torque (2640 rpm)."""
    velocity_gain_v_per_rad_s: float = 2.0
    """kv of the velocity loop V = kv (w_des - w), volts per rad/s (robot: 2; randomised 2..4)."""
    voltage_limit_v: float = 15.0
    """The velocity loop's voltage clip, volts."""
    lateral_friction: float = 0.8
    """Coulomb friction coefficient of the shell (the ground's is 1, PyBullet multiplies them)."""
    control_period_s: float = 0.012
    """One environment step (paper's simulation: 12 ms, about 83 Hz)."""
    physics_dt_s: float = 0.003
    """One physics step; control_period_s must be a whole number of them."""
    firmware_loop: bool = False
    """Firmware loop: V from the step's start speed, action_delay_s late (False: V each substep)."""
    action_delay_s: float = 0.003
    """With firmware_loop, step start to the new voltage (at most a period): firmware_delay_s()
    (3.5 ms) on the 3 ms grid (tests/test_firmware_files.py checks it); randomize: 0.5-2x."""

    def __post_init__(self):
        shell.check_ranges(self, {
            "shell_wall_mass_kg": (1e-3, 10.0), "core_mass_kg": (0.0, 10.0),
            "core_radius_m": (0.0, 1.0), "pendulum_mass_kg": (1e-3, 10.0),
            "pendulum_offset_m": (0.0, 1.0),
            "pendulum_radius_m": (0.0, 1.0), "stall_torque_nm": (1e-4, 100.0),
            "no_load_speed_rad_s": (1.0, 1e4), "velocity_gain_v_per_rad_s": (0.0, 100.0),
            "voltage_limit_v": (0.1, 100.0), "lateral_friction": (0.0, 10.0),
            "control_period_s": (1e-4, 1.0), "physics_dt_s": (1e-5, 0.1)})
        shell.check_ranges(self, {"action_delay_s": (0.0, self.control_period_s)})
        self.substeps()

    def substeps(self) -> int:
        ratio = self.control_period_s / self.physics_dt_s
        if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise ValueError(f"control_period_s={self.control_period_s} must be a whole number "
                             f"(>= 1) of physics_dt_s={self.physics_dt_s}; the ratio is "
                             f"{ratio:.6g}")
        return int(round(ratio))


@dataclass
class TaskConfig:
    """What the environment asks of the robot."""
    terrain: str = "flat"
    """"flat" or "rough" (a height field of 0.1 m cells, random heights)."""
    randomize: bool = False
    """Domain randomisation: friction 0.1-1, mass sigma 30 g, centre of mass sigma 1 cm, kv 2-4."""
    episode_s: float = 10.0
    """Episode length: step() reports truncated=True after round(episode_s / control period)."""
    command_period_s: tuple = (3.0, 5.0)
    """The command is resampled after a uniform time in this range; None keeps it (set_command)."""
    command_mode: str = "direction"
    """"direction" (the authors'): random every command_period_s; "waypoints": to random targets,
    next within waypoint_radius_m; "tape": tape_lookahead_m ahead on a random tape laid as often."""
    waypoint_distance_m: tuple = (1.0, 3.0)
    waypoint_radius_m: float = 0.2
    tape_lookahead_m: float = 0.4
    coast_steps: int = 100
    """Of every coast_period steps, the first coast_steps force the action to 0; 0: off."""
    coast_period: int = 400
    coast_random_phase: bool = True
    """Start at a random point of the coast period, so parallel rollouts mix coasting and acting."""
    stick_range: tuple = (1.0, 1.0)
    """The stick's deflection (the command's length), drawn uniformly with each new direction or
    waypoint: (1, 1) is full stick, the authors' task; (STICK_PRECISE, 1) covers both gaits."""
    max_lean_deg: float = 90.0
    """Reset: the body leans 0..this about a random horizontal axis from lying on its side."""
    terrain_size_m: float = 5.0
    terrain_height_m: tuple = (0.003, 0.033)
    reward_weights: dict = field(default_factory=lambda: dict(REWARD_WEIGHTS))

    def __post_init__(self):
        for name, allowed in (("terrain", ("flat", "rough")),
                              ("command_mode", ("direction", "waypoints", "tape"))):
            if getattr(self, name) not in allowed:
                raise ValueError(f"TaskConfig.{name} = {getattr(self, name)!r} must be one of "
                                 f"{allowed}")
        shell.check_ranges(self, {"episode_s": (0.012, 1e5), "coast_steps": (0, 1e9),
                                  "coast_period": (1, 1e9), "max_lean_deg": (0.0, 90.0),
                                  "terrain_size_m": (1.5, 100.0), "waypoint_radius_m": (0.01, 10.0),
                                  "tape_lookahead_m": (0.01, 10.0)})
        if set(self.reward_weights) != set(REWARD_WEIGHTS):
            raise ValueError(f"reward_weights has {sorted(self.reward_weights)}; it needs exactly "
                             f"{sorted(REWARD_WEIGHTS)}")
        for name, (low, high) in (("command_period_s", (0.012, 1e5)),
                                  ("terrain_height_m", (0.0, 1.0)),
                                  ("stick_range", (STICK_PRECISE, STICK_FULL)),
                                  ("waypoint_distance_m", (0.1, self.terrain_size_m - 1.0))):
            value = getattr(self, name)
            if value is not None and not (len(value) == 2 and low <= value[0] <= value[1] <= high):
                raise ValueError(f"TaskConfig.{name} = {value!r} must be (low, high) with "
                                 f"{low} <= low <= high <= {high}")


def episode_steps(task: TaskConfig, params: RockParams) -> int:
    """The one time limit: control steps in an episode of task.episode_s."""
    return int(round(task.episode_s / params.control_period_s))


class State(NamedTuple):
    """The shell's world pose and velocities, and the motor joint's angle and velocity."""
    position: tuple
    quat: tuple                    # (x, y, z, w), PyBullet's order
    linear: tuple
    angular: tuple
    motor_angle: float
    motor_velocity: float


@dataclass(frozen=True)
class JumpManeuver:
    """Jump (paper III-B): aim, spin up, coast; defaults: best of jump.py --sweep, in firmware."""
    volts: float = 15.0
    """Open-loop motor voltage during the spin-up (the model's whole range)."""
    spin_s: float = 0.36
    """How long the voltage is applied."""
    start_angle_rad: float = math.pi
    """Pendulum angle from u when the spin-up starts."""


def motor_torque(params: RockParams, target_rad_s, velocity_rad_s, gain=None) -> float:
    """The paper's motor model: V = clip(kv (w_des - w), -15, 15); torque = stall (V/15 - w/w_0)."""
    gain = params.velocity_gain_v_per_rad_s if gain is None else gain
    return volts_torque(params, gain * (target_rad_s - velocity_rad_s), velocity_rad_s)


def volts_torque(params: RockParams, volts, velocity_rad_s) -> float:
    """Torque at a commanded voltage (clipped to the limit) and speed: stall (V/15 - w/w_0)."""
    volts = min(max(volts, -params.voltage_limit_v), params.voltage_limit_v)
    return params.stall_torque_nm * (volts / params.voltage_limit_v
                                     - velocity_rad_s / params.no_load_speed_rad_s)


def rotation_matrix(quat_xyzw) -> np.ndarray:
    """Body-to-world rotation; its columns are u, v, w in the world frame."""
    x, y, z, w = quat_xyzw
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def projection_angle(quat_xyzw, direction, motor_angle=None) -> float:
    """Pendulum angle theta from u whose ground projection points along direction (paper eq. 1-2).

    theta = atan2(u_x d_y - u_y d_x, v_y d_x - v_x d_y), plus pi when w_z < 0 (eq. 2). Given
    motor_angle, theta is unwrapped to the nearest equivalent angle (the turn the motor makes). At
    w_z = 0 the branch flips with rounding: for d along the rolling direction every theta projects
    onto d's line (atan2(0, 0)), else it jumps by pi; a sphere is always there (docs/DESIGN.md)."""
    rotation = rotation_matrix(quat_xyzw)
    u, v, w = rotation[:, 0], rotation[:, 1], rotation[:, 2]
    dx, dy = direction
    theta = math.atan2(u[0] * dy - u[1] * dx, v[1] * dx - v[0] * dy)
    if w[2] < 0:
        theta += math.pi
    if motor_angle is not None:
        theta = motor_angle + math.remainder(theta - motor_angle, 2 * math.pi)
    return theta


def observation_frame(last_action, command, quat_xyzw, gyro_body_rad_s, motor_angle,
                      motor_velocity) -> np.ndarray:
    """One frame of paper Table 1 in OBS_SPEC order, scaled, clipped to [-1, 1], with w >= 0."""
    x, y, z, w = quat_xyzw
    if w < 0:                                       # q and -q are the same rotation
        x, y, z, w = -x, -y, -z, -w
    theta = projection_angle(quat_xyzw, command)
    values = {"last_action": last_action, "command_x": command[0], "command_y": command[1],
              "quat_w": w, "quat_x": x, "quat_y": y, "quat_z": z,
              "gyro_w_rad_s": gyro_body_rad_s[2], "gyro_u_rad_s": gyro_body_rad_s[0],
              "gyro_v_rad_s": gyro_body_rad_s[1], "motor_velocity_rad_s": motor_velocity,
              "sin_motor_angle": math.sin(motor_angle), "cos_motor_angle": math.cos(motor_angle),
              "sin_projection_angle": math.sin(theta), "cos_projection_angle": math.cos(theta)}
    raw = np.array([values[name] for name, _ in OBS_SPEC])  # the order lives in OBS_SPEC only
    return np.clip(raw * OBS_SCALES, -1.0, 1.0)


def unit_command(direction) -> np.ndarray:
    d = np.asarray(direction, dtype=float).reshape(-1)
    norm = np.linalg.norm(d) if d.shape == (2,) and np.all(np.isfinite(d)) else 0.0
    if norm < 1e-9:
        raise ValueError(f"command direction {direction!r} must be a finite, non-zero 2-vector")
    return d / norm


STICK_DEAD_ZONE = 0.1
"""Smaller deflections are centred: action 0 (the authors' coasting, not a free-wheeling motor)."""
STICK_PRECISE = 0.5
"""The precise gait's deflection: a both-gaits policy keeps course as the projection controller."""
STICK_FULL = 1.0
"""The fast gait's deflection: the authors' task, speed along the command."""


def stick_command(vector):
    """The policy's command (paper Table 1, scale 1) from a stick vector: its direction, its length
    (the deflection, 0-1) clipped to [STICK_PRECISE, STICK_FULL]; None in the dead zone (coast)."""
    v = np.asarray(vector, dtype=float).reshape(-1)
    if v.shape != (2,) or not np.all(np.isfinite(v)):
        raise ValueError(f"stick {vector!r} must be a finite 2-vector")
    deflection = float(np.hypot(*v))
    if deflection > STICK_FULL + 1e-6:
        raise ValueError(f"stick {vector!r} has length {deflection:.4g}; it must be in [0, "
                         f"{STICK_FULL}] (the deflection)")
    if deflection < STICK_DEAD_ZONE:
        return None
    return v / deflection * min(max(deflection, STICK_PRECISE), STICK_FULL)


def stick(direction, deflection=STICK_FULL) -> np.ndarray:
    """The stick vector deflection x the unit vector of direction (any non-zero 2-vector)."""
    if not 0.0 <= deflection <= STICK_FULL:
        raise ValueError(f"deflection={deflection!r} must be in [0, {STICK_FULL}]")
    return deflection * unit_command(direction)


def gait(command) -> np.ndarray:
    """A command's (N, 2) or (2,) gait by length: 0 at STICK_PRECISE, linear to 1 at STICK_FULL."""
    length = np.linalg.norm(np.asarray(command, dtype=float), axis=-1)
    return np.clip((length - STICK_PRECISE) / (STICK_FULL - STICK_PRECISE), 0.0, 1.0)


def quat_from_matrix(rotation) -> list:
    r = rotation
    w = math.sqrt(max(0.0, 1 + r[0, 0] + r[1, 1] + r[2, 2])) / 2
    x = math.copysign(math.sqrt(max(0.0, 1 + r[0, 0] - r[1, 1] - r[2, 2])) / 2, r[2, 1] - r[1, 2])
    y = math.copysign(math.sqrt(max(0.0, 1 - r[0, 0] + r[1, 1] - r[2, 2])) / 2, r[0, 2] - r[2, 0])
    z = math.copysign(math.sqrt(max(0.0, 1 - r[0, 0] - r[1, 1] + r[2, 2])) / 2, r[1, 0] - r[0, 1])
    return [x, y, z, w]


REWARD_WEIGHTS = {"direction": 100.0, "misalignment": -50.0, "regularise": 1.0, "action_rate": -1.0,
                  "motor_velocity_rate": -0.1, "keep_rolling": 3.0, "drift": 0.0, "heading": 0.0,
                  "cross_track": 0.0}
"""The authors' reward weights, and ours (0: off): "drift", the mean sideways velocity; "heading",
the mean velocity's angle from the command over pi; "cross_track", metres off the tape."""
DRIFT_TIME_S = 0.5
"""Time constant of the velocity average of the drift term: longer than the shell's wobble."""
HEADING_MIN_SPEED_M_S = 0.05
"""Below this averaged speed the heading term is at its worst: standing still does not avoid it."""


def reward_terms(velocity_xy, command, action, previous_action, motor_velocity,
                 previous_motor_velocity, w_roll, weights, dt, mean_velocity_xy=None,
                 cross_track_m=0.0) -> dict:
    """The reward terms, each weight x term x control period; drift and heading use mean_velocity_xy
    (averaged over DRIFT_TIME_S; default velocity_xy), cross_track cross_track_m (from the tape)."""
    normal = np.array([-command[1], command[0]])
    along, across = float(velocity_xy @ command), float(velocity_xy @ normal)
    mean = velocity_xy if mean_velocity_xy is None else mean_velocity_xy
    drift, rolling = float(mean @ normal), min(abs(w_roll), 1.0)
    heading = (abs(math.atan2(drift, float(mean @ command))) / math.pi
               if math.hypot(*mean) >= HEADING_MIN_SPEED_M_S else 1.0)
    raw = {"direction": min(along, 0.5), "misalignment": abs(across), "drift": abs(drift),
           "regularise": math.exp(-4 * action ** 2),
           "action_rate": (action - previous_action) ** 2 * rolling,
           "motor_velocity_rate": (motor_velocity - previous_motor_velocity) ** 2 * rolling,
           "keep_rolling": rolling, "heading": heading, "cross_track": abs(cross_track_m)}
    return {name: weights[name] * value * dt for name, value in raw.items()}


def projection_error(obs) -> np.ndarray:
    """wrap(theta - q) in [-pi, pi), newest frame of obs (B, OBS_SIZE): the angle left to turn."""
    obs, col = np.atleast_2d(obs), OBS_INDEX
    motor = np.arctan2(obs[:, col["sin_motor_angle"]], obs[:, col["cos_motor_angle"]])  # (B,)
    theta = np.arctan2(obs[:, col["sin_projection_angle"]], obs[:, col["cos_projection_angle"]])
    return np.remainder(theta - motor + np.pi, 2 * np.pi) - np.pi


def projection_law(error, rate=0.0, kp=20.0, kd=0.0, ramp_rad=0.0):
    """Projection controller action (kp e + kd de/dt) / ACTION_SCALE_RAD_S in [-1, 1], e any shape;
    ramp_rad > 0 (the recipe's teacher) makes its jump at e = +-pi a ramp a network can imitate."""
    action = np.clip((kp * error + kd * rate) / ACTION_SCALE_RAD_S, -1.0, 1.0)
    if ramp_rad > 0:
        action = np.sign(error) * np.minimum(np.abs(action), (np.pi - np.abs(error)) / ramp_rad)
    return action


class ProjectionController:
    """Paper eq. 1-2, tracked by a PD loop on e = wrap(theta - q) from the observation alone."""

    def __init__(self, kp_rad_s_per_rad: float = 20.0, kd_rad_s_per_rad_s: float = 0.0,
                 dt_s: float = 0.012):
        self.kp, self.kd, self.dt = kp_rad_s_per_rad, kd_rad_s_per_rad_s, dt_s
        shell.check_ranges(self, {"kp": (0.0, 1e4), "kd": (0.0, 1e4), "dt": (1e-5, 10.0)})
        self.reset()

    def reset(self):
        self.previous_error = None

    def __call__(self, obs) -> np.ndarray:
        obs = np.asarray(obs, dtype=float).reshape(-1)
        if obs.shape != (OBS_SIZE,):
            raise ValueError(f"observation of {obs.size} values; the controller takes {OBS_SIZE} "
                             "(robot.OBS_SPEC x OBS_HISTORY)")
        error = float(projection_error(obs)[0])
        rate = 0.0 if self.previous_error is None \
            else math.remainder(error - self.previous_error, 2 * math.pi) / self.dt
        self.previous_error = error
        return np.array([projection_law(error, rate, self.kp, self.kd)], dtype=np.float32)


class StallRecovery:
    """Stall recovery around any controller (docs/concepts/projection_controller.md, "The stall").

    Stalled: a shell at rest (|gyro w| < rest_rad_s) on its projection angle (|e| < error_rad), the
    stick deflected: near the w_z = 0 singularity the controller asks for almost nothing and nothing
    moves again. Stalled for hold_s, it kicks (the action kick for kick_s) and hands back; after
    retries kicks with no clear_s rolling free between them it gives up (gave_up: a robot against a
    wall) until the stick is centred or reset() (rolling free resets the count, not a give-up).
    fired counts the kicks. The observation keeps the last command, so the driver passes the
    operator's stick (robot.stick; None: deflected); a centred one never fires, and a driver
    holding action 0 (coasting, stop, jump) passes one."""

    def __init__(self, controller, rest_rad_s=0.5, error_rad=0.25, hold_s=1.2, kick=1.0,
                 kick_s=0.24, retries=5, clear_s=2.0, dt_s=0.012):
        self.controller, self.rest_rad_s, self.error_rad, self.kick = controller, rest_rad_s, \
            error_rad, kick
        self.hold_s, self.kick_s, self.clear_s, self.dt_s = hold_s, kick_s, clear_s, dt_s
        self.retries = retries
        if not isinstance(retries, (int, np.integer)) or isinstance(retries, bool):
            raise ValueError(f"StallRecovery.retries = {retries!r} must be an integer in [1, 100]")
        shell.check_ranges(self, {"rest_rad_s": (1e-3, 24.0), "error_rad": (1e-3, math.pi),
                                  "kick": (-1.0, 1.0), "retries": (1, 100), "dt_s": (1e-4, 1.0)})
        if abs(kick) < 0.1:
            raise ValueError(f"StallRecovery.kick = {kick!r} must be 0.1 to 1 in size (or -)")
        shell.check_ranges(self, {"hold_s": (dt_s, 60.0), "kick_s": (dt_s, 10.0),
                                  "clear_s": (dt_s, 60.0)})
        self.steps = {k: round(getattr(self, k) / dt_s) for k in ("hold_s", "kick_s", "clear_s")}
        self.reset()

    def reset(self):
        self.still = self.free = self.kicking = self.attempts = self.fired = 0
        self.gave_up = False
        if hasattr(self.controller, "reset"):
            self.controller.reset()

    def stalled(self, obs) -> np.ndarray:
        """(B,) True where observations (B, 45) or (45,) are at rest on the projection angle."""
        obs, col = np.atleast_2d(obs), OBS_INDEX["gyro_w_rad_s"]
        rolling = np.abs(obs[:, col] / OBS_SCALES[col])                                   # (B,)
        return (rolling < self.rest_rad_s) & (np.abs(projection_error(obs)) < self.error_rad)

    def __call__(self, obs, stick=None) -> np.ndarray:
        obs = np.asarray(obs, dtype=float).reshape(-1)
        if obs.shape != (OBS_SIZE,) or not np.all(np.isfinite(obs)):
            raise ValueError(f"observation {obs!r} must be {OBS_SIZE} finite values")
        action = self.controller(obs)   # every step: its state and its timing stay a driving step's
        if stick is not None and stick_command(stick) is None:    # centred (checked): re-armed
            self.still = self.kicking = self.attempts = 0
            self.gave_up = False
            return action
        if self.kicking:
            self.kicking -= 1
            return np.array([self.kick], dtype=np.float32)
        stalled = bool(self.stalled(obs)[0])
        self.still, self.free = (self.still + 1, 0) if stalled else (0, self.free + 1)
        if self.free >= self.steps["clear_s"]:
            self.attempts = 0
        if self.still < self.steps["hold_s"] or self.gave_up:
            return action
        self.still, self.gave_up = 0, self.attempts >= self.retries
        if self.gave_up:
            return action
        self.attempts, self.fired, self.kicking = (self.attempts + 1, self.fired + 1,
                                                   self.steps["kick_s"] - 1)
        return np.array([self.kick], dtype=np.float32)
