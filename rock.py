"""ROCK in PyBullet as a Gymnasium environment, and the paper's projection controller.

    python -c "import rock; print(rock.evaluate_tracking(rock.ProjectionController(), episodes=2, terrain='flat'))"

The robot: the shell of shell.py (body frame: z is the motor axis w, x is u, y is v) as the base, the pendulum as one
link on a revolute joint about z through the origin, its centre of mass at pendulum_offset_m along the link's x.
The motor angle q is the joint angle: the pendulum points along cos(q) u + sin(q) v. The only actuator is the
authors' motor model (a velocity loop commanding a voltage, torque from the voltage and the back-EMF), applied
as a torque every physics step; PyBullet's own joint motor is switched off.

A controller is any callable obs (45,) -> action (1,) in [-1, 1] with an optional reset(); the action is the
target motor velocity over ACTION_SCALE_RAD_S. The trained policy and the int8 model share this interface.
"""
from dataclasses import dataclass, field, replace
import math
import os
import sys

import gymnasium
import numpy as np
import pybullet as p

import shell

ACTION_SCALE_RAD_S = 21.0
"""An action of 1 is a target motor velocity of 21 rad/s (paper, section II-B-2)."""

# paper Table 1: the 15 values of one step, in this order, each scaled then clipped to [-1, 1].
OBS_SPEC = (
    ("last_action", 1.0),
    ("command_x", 1.0), ("command_y", 1.0),
    ("quat_w", 1.0), ("quat_x", 1.0), ("quat_y", 1.0), ("quat_z", 1.0),
    ("gyro_w_rad_s", 1 / 24), ("gyro_u_rad_s", 1 / 12), ("gyro_v_rad_s", 1 / 12),
    ("motor_velocity_rad_s", 1 / 37.5),
    ("sin_motor_angle", 1.0), ("cos_motor_angle", 1.0),
    ("sin_projection_angle", 1.0), ("cos_projection_angle", 1.0),
)
OBS_HISTORY = 3
"""Frames per observation, newest first: obs = [frame(t), frame(t-1), frame(t-2)] (time-major, 3 x 15 = 45)."""
OBS_SIZE = len(OBS_SPEC) * OBS_HISTORY
OBS_SCALES = np.array([scale for _, scale in OBS_SPEC])
OBS_INDEX = {name: i for i, (name, _) in enumerate(OBS_SPEC)}          # name -> column of the newest frame


@dataclass
class RockParams:
    """Physical model. Defaults from the facts sheet of the real robot."""
    shape: shell.ShellParams = field(default_factory=shell.ShellParams)
    """Shape of the shell (collision: its convex hull; see README, "what the simulator collides with")."""
    collision_resolution: tuple = (24, 8)
    """(n_around, n_rings) of the coarser mesh whose hull the simulator collides with: 362 vertices, at most
    1.1 mm inside the fine shell's hull, and 6x faster on rough ground than the 3010-vertex hull (README)."""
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
    """kv of the velocity loop V = kv (w_des - w), volts per rad/s (robot: 2; randomised in 2..4)."""
    voltage_limit_v: float = 15.0
    """The velocity loop's voltage clip, volts."""
    lateral_friction: float = 0.8
    """Coulomb friction coefficient of the shell (the ground's is 1, PyBullet multiplies them)."""
    rolling_friction: float = 0.0
    """PyBullet rolling friction of the shell, metres."""
    spinning_friction: float = 0.0
    """PyBullet spinning (torsional) friction of the shell, metres."""
    control_period_s: float = 0.012
    """One environment step (paper's simulation: 12 ms, about 83 Hz)."""
    physics_dt_s: float = 0.003
    """One physics step; control_period_s must be a whole number of them."""

    def substeps(self) -> int:
        ratio = self.control_period_s / self.physics_dt_s
        if not (self.physics_dt_s > 0 and abs(ratio - round(ratio)) < 1e-9 and round(ratio) >= 1):
            raise ValueError(f"control_period_s={self.control_period_s} must be a whole number (>= 1) of "
                             f"physics_dt_s={self.physics_dt_s}; the ratio is {ratio:.6g}")
        return int(round(ratio))


@dataclass(frozen=True)
class JumpManeuver:
    """The jump (paper III-B): aim the pendulum at start_angle_rad, then volts for spin_s, then coast.
    Defaults: the best of `python examples/jump.py sweep`. deploy.write_firmware generates them into the firmware."""
    volts: float = 15.0
    """Open-loop motor voltage during the spin-up (the model's whole range)."""
    spin_s: float = 0.36
    """How long the voltage is applied."""
    start_angle_rad: float = math.pi
    """Pendulum angle from u when the spin-up starts."""


def motor_torque(params: RockParams, target_rad_s: float, velocity_rad_s: float, gain=None) -> float:
    """The authors' motor model: V = clip(kv (w_des - w), -15, 15); torque = stall (V / 15 - w / w_no_load)."""
    gain = params.velocity_gain_v_per_rad_s if gain is None else gain
    return volts_torque(params, gain * (target_rad_s - velocity_rad_s), velocity_rad_s)


def volts_torque(params: RockParams, volts: float, velocity_rad_s: float) -> float:
    """Torque of the motor at a commanded voltage (clipped to the limit) and speed: stall (V / 15 - w / w_no_load)."""
    volts = min(max(volts, -params.voltage_limit_v), params.voltage_limit_v)
    return params.stall_torque_nm * (volts / params.voltage_limit_v - velocity_rad_s / params.no_load_speed_rad_s)


def rotation_matrix(quat_xyzw) -> np.ndarray:
    """Body-to-world rotation; its columns are u, v, w in the world frame."""
    x, y, z, w = quat_xyzw
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def projection_angle(quat_xyzw, direction, motor_angle=None) -> float:
    """Pendulum angle theta from u whose ground projection points along direction (paper eq. 1-2).

    theta = atan2(u_x d_y - u_y d_x, v_y d_x - v_x d_y), plus pi when w_z < 0 (eq. 2). With motor_angle, theta is
    unwrapped to the equivalent angle nearest it (the rotation the motor should make). When the motor axis is
    exactly horizontal (w_z = 0) every theta projects onto the line of d and the sign flips: the singularity
    that stops a spherical shell (README)."""
    rotation = rotation_matrix(quat_xyzw)
    u, v, w = rotation[:, 0], rotation[:, 1], rotation[:, 2]
    dx, dy = direction
    theta = math.atan2(u[0] * dy - u[1] * dx, v[1] * dx - v[0] * dy)
    if w[2] < 0:
        theta += math.pi
    if motor_angle is not None:
        theta = motor_angle + math.remainder(theta - motor_angle, 2 * math.pi)
    return theta


def observation_frame(last_action, command, quat_xyzw, gyro_body_rad_s, motor_angle, motor_velocity) -> np.ndarray:
    """One frame of paper Table 1, scaled and clipped to [-1, 1], in OBS_SPEC order.

    The quaternion is given as (w, x, y, z) with w >= 0 (q and -q are the same rotation; one sign for all)."""
    x, y, z, w = quat_xyzw
    if w < 0:
        x, y, z, w = -x, -y, -z, -w
    theta = projection_angle(quat_xyzw, command)
    raw = np.array([last_action, command[0], command[1], w, x, y, z,
                    gyro_body_rad_s[2], gyro_body_rad_s[0], gyro_body_rad_s[1], motor_velocity,
                    math.sin(motor_angle), math.cos(motor_angle), math.sin(theta), math.cos(theta)])
    return np.clip(raw * OBS_SCALES, -1.0, 1.0)


def _unit_command(direction) -> np.ndarray:
    d = np.asarray(direction, dtype=float).reshape(-1)
    norm = np.linalg.norm(d) if d.shape == (2,) and np.all(np.isfinite(d)) else 0.0
    if norm < 1e-9:
        raise ValueError(f"command direction {direction!r} must be a finite, non-zero 2-vector")
    return d / norm


@dataclass
class TaskConfig:
    """What the environment asks of the robot (reward weights: the authors', each times the control period)."""
    terrain: str = "flat"
    """"flat" or "rough" (a height field of 0.1 m cells, random heights)."""
    randomize: bool = False
    """Domain randomisation: friction 0.1-1, mass shift sigma 30 g, centre-of-mass shift sigma 1 cm, kv 2-4."""
    episode_s: float = 10.0
    command_period_s: tuple = (3.0, 5.0)
    """The command direction is resampled after a uniform time in this range; None keeps it (set_command)."""
    command_mode: str = "direction"
    """"direction": a random unit vector resampled every command_period_s (the authors'). "waypoints": the direction
    from the robot to a random target point, recomputed every step, with a new target once the robot is within
    waypoint_radius_m: what the operator of the paper's rectangle does (the rectangle itself is never a target)."""
    waypoint_distance_m: tuple = (1.0, 3.0)
    waypoint_radius_m: float = 0.2
    coast_steps: int = 100
    """Of every coast_period steps, the first coast_steps force the action to 0 (coasting and restarts); 0: off."""
    coast_period: int = 400
    max_lean_deg: float = 90.0
    """Reset: the body leans 0..this about a random horizontal axis from lying on its side."""
    terrain_size_m: float = 5.0
    terrain_height_m: tuple = (0.003, 0.033)
    reward_weights: dict = field(default_factory=lambda: {
        "direction": 100.0, "misalignment": -50.0, "regularise": 1.0, "action_rate": -1.0,
        "motor_velocity_rate": -0.1, "keep_rolling": 3.0})


class RockEnv(gymnasium.Env):
    """Observation: OBS_SIZE values in [-1, 1] (OBS_SPEC x OBS_HISTORY). Action: target motor velocity / 21 rad/s."""
    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 83}

    def __init__(self, render_mode=None, params: RockParams | None = None, task: TaskConfig | None = None, **task_kw):
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ValueError(f"render_mode={render_mode!r} must be None or one of {self.metadata['render_modes']}")
        if render_mode == "human" and sys.platform.startswith("linux") and not os.environ.get("DISPLAY"):
            # PyBullet's GUI would exit the whole process without a display.
            raise RuntimeError("render_mode='human' needs a display (DISPLAY is not set); use 'rgb_array' headless")
        self.params = params or RockParams()
        self.task = replace(task or TaskConfig(), **task_kw)
        if self.task.terrain not in ("flat", "rough"):
            raise ValueError(f"terrain={self.task.terrain!r} must be 'flat' or 'rough'")
        if self.task.command_mode not in ("direction", "waypoints"):
            raise ValueError(f"command_mode={self.task.command_mode!r} must be 'direction' or 'waypoints'")
        self.substeps = self.params.substeps()
        self.render_mode = render_mode
        self.action_space = gymnasium.spaces.Box(-1.0, 1.0, (1,), np.float32)
        self.observation_space = gymnasium.spaces.Box(-1.0, 1.0, (OBS_SIZE,), np.float32)
        self.mesh = shell.make_shell(self.params.shape)
        wall = shell.mass_properties(self.mesh, self.params.shell_wall_mass_kg, thickness_m=self.params.shape.wall_m)
        core = 0.4 * self.params.core_mass_kg * self.params.core_radius_m ** 2
        self.shell_inertia = np.diag(wall["inertia_kg_m2"]) + core                   # off-diagonals are < 1e-7
        self.pendulum_inertia = 0.4 * self.params.pendulum_mass_kg * self.params.pendulum_radius_m ** 2
        self.client = p.connect(p.GUI if render_mode == "human" else p.DIRECT)
        self._closed = False
        cid = self.client
        p.setGravity(0, 0, -9.81, physicsClientId=cid)
        p.setPhysicsEngineParameter(fixedTimeStep=self.params.physics_dt_s, numSubSteps=1, physicsClientId=cid)
        n_around, n_rings = self.params.collision_resolution
        self.collision_mesh = shell.make_shell(replace(self.params.shape, n_around=n_around, n_rings=n_rings))
        self.shell_shape = p.createCollisionShape(p.GEOM_MESH, vertices=self.collision_mesh.vertices.tolist(),
                                                  physicsClientId=cid)     # a vertex list becomes its convex hull
        self.shell_visual = -1
        if render_mode is not None:
            self.shell_visual = p.createVisualShape(p.GEOM_MESH, vertices=self.mesh.vertices.tolist(),
                                                    indices=self.mesh.faces.reshape(-1).tolist(),
                                                    rgbaColor=[0.9, 0.6, 0.2, 1], physicsClientId=cid)
        self.ground = self.robot = None
        self.ground_offset_m = 0.0

    # -- building the world -------------------------------------------------------------------------------------
    def _build_ground(self):
        cid, task = self.client, self.task
        if self.ground is not None:
            p.removeBody(self.ground, physicsClientId=cid)
        if task.terrain == "flat":
            shape = p.createCollisionShape(p.GEOM_PLANE, physicsClientId=cid)
            self.ground_offset_m = 0.0
            self.ground = p.createMultiBody(0, shape, physicsClientId=cid)
        else:
            n = int(round(task.terrain_size_m / 0.1)) + 1
            heights = self.np_random.uniform(*task.terrain_height_m, size=(n, n))
            shape = p.createCollisionShape(p.GEOM_HEIGHTFIELD, meshScale=[0.1, 0.1, 1.0],
                                           heightfieldData=heights.reshape(-1).tolist(),
                                           numHeightfieldRows=n, numHeightfieldColumns=n, physicsClientId=cid)
            # PyBullet centres a height field on the middle of its height range.
            self.ground_offset_m = 0.5 * (heights.min() + heights.max())
            self.ground = p.createMultiBody(0, shape, basePosition=[0, 0, self.ground_offset_m],
                                            physicsClientId=cid)
            self.terrain_heights = heights
        p.changeDynamics(self.ground, -1, lateralFriction=1.0, physicsClientId=cid)

    def _build_robot(self, rng):
        cid, prm = self.client, self.params
        if self.robot is not None:
            p.removeBody(self.robot, physicsClientId=cid)
        mass = np.array([prm.shell_wall_mass_kg + prm.core_mass_kg, prm.pendulum_mass_kg])
        com_shift = np.zeros((2, 3))
        friction, self.gain = prm.lateral_friction, prm.velocity_gain_v_per_rad_s
        if self.task.randomize:
            mass = np.maximum(mass + rng.normal(0, 0.030, 2), 0.5 * mass)
            com_shift = np.clip(rng.normal(0, 0.01, (2, 3)), -0.02, 0.02)
            friction, self.gain = rng.uniform(0.1, 1.0), rng.uniform(2.0, 4.0)
        self.robot = p.createMultiBody(
            baseMass=mass[0], baseCollisionShapeIndex=self.shell_shape, baseVisualShapeIndex=self.shell_visual,
            baseInertialFramePosition=com_shift[0].tolist(),
            linkMasses=[mass[1]], linkCollisionShapeIndices=[-1], linkVisualShapeIndices=[-1],
            linkPositions=[[0, 0, 0]], linkOrientations=[[0, 0, 0, 1]],
            linkInertialFramePositions=[(np.array([prm.pendulum_offset_m, 0, 0]) + com_shift[1]).tolist()],
            linkInertialFrameOrientations=[[0, 0, 0, 1]], linkParentIndices=[0],
            linkJointTypes=[p.JOINT_REVOLUTE], linkJointAxis=[[0, 0, 1]], physicsClientId=cid)
        p.changeDynamics(self.robot, -1, lateralFriction=friction, rollingFriction=prm.rolling_friction,
                         spinningFriction=prm.spinning_friction, linearDamping=0.0, angularDamping=0.0,
                         localInertiaDiagonal=self.shell_inertia.tolist(), physicsClientId=cid)
        # PyBullet's default joint-speed clamp (100 rad/s) stays: raised, the spinning pendulum blew the simulation
        # up above about 150 rad/s at every physics step tried (3, 1, 0.5 ms); README, "Jumping".
        p.changeDynamics(self.robot, 0, jointDamping=0.0, linearDamping=0.0, angularDamping=0.0,
                         localInertiaDiagonal=[self.pendulum_inertia] * 3,
                         physicsClientId=cid)
        p.setJointMotorControl2(self.robot, 0, p.VELOCITY_CONTROL, force=0.0, physicsClientId=cid)
        self.com_shift_m = com_shift[0]

    def _random_pose(self, rng, position_xy, yaw=None):
        """Lying on its side (motor axis horizontal), rolled randomly, leaned 0..max_lean about a horizontal axis.
        yaw (rad) fixes the direction it can roll in: the motor axis is then along (-sin yaw, cos yaw, 0)."""
        side = shell._rotation([1, 0, 0], -np.pi / 2) @ shell._rotation([0, 0, 1], rng.uniform(0, 2 * np.pi))
        heading = shell._rotation([0, 0, 1], rng.uniform(0, 2 * np.pi) if yaw is None else float(yaw))
        lean_axis = heading @ np.array([1.0, 0, 0])
        lean = shell._rotation(lean_axis, np.radians(rng.uniform(0, self.task.max_lean_deg)))
        rotation = lean @ heading @ side
        lowest = -(self.collision_mesh.vertices @ rotation.T)[:, 2].min()
        ground = self.ground_offset_m + (self.task.terrain_height_m[1] if self.task.terrain == "rough" else 0.0)
        position = [position_xy[0], position_xy[1], ground + lowest + 0.002]
        return position, _quat_from_matrix(rotation)

    # -- the Gymnasium interface --------------------------------------------------------------------------------
    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        options = dict(options or {})
        allowed = {"command", "position", "motor_angle", "yaw"}
        if set(options) - allowed:
            raise ValueError(f"unknown reset options {sorted(set(options) - allowed)}; allowed: {sorted(allowed)}")
        rng = self.np_random
        if self.ground is None or self.task.terrain == "rough":
            self._build_ground()
        self._build_robot(rng)
        position, quat = self._random_pose(rng, options.get("position", (0.0, 0.0)), options.get("yaw"))
        p.resetBasePositionAndOrientation(self.robot, position, quat, physicsClientId=self.client)
        p.resetBaseVelocity(self.robot, [0, 0, 0], [0, 0, 0], physicsClientId=self.client)
        motor_angle = options.get("motor_angle", rng.uniform(-np.pi, np.pi))
        p.resetJointState(self.robot, 0, float(motor_angle), 0.0, physicsClientId=self.client)
        if "command" in options:
            self.command = _unit_command(options["command"])
        else:
            angle = rng.uniform(-np.pi, np.pi)
            self.command = np.array([np.cos(angle), np.sin(angle)])
        self.steps = 0
        self.next_command_step = self._command_interval(rng)
        self.waypoint = None
        if self.task.command_mode == "waypoints" and "command" not in options:
            self._next_waypoint(np.asarray(position[:2]), rng)
            self.next_command_step = None
        self.last_action = 0.0
        self.last_motor_velocity = 0.0
        frame = self._frame()
        self.history = [frame] * OBS_HISTORY
        return self._observation(), self._info({})

    def _command_interval(self, rng):
        if self.task.command_period_s is None:
            return None
        low, high = self.task.command_period_s
        return self.steps + int(round(rng.uniform(low, high) / self.params.control_period_s))

    def _next_waypoint(self, position_xy, rng):
        """A target waypoint_distance_m away in a random direction, kept 0.5 m inside the terrain's edge."""
        limit = self.task.terrain_size_m / 2 - 0.5
        while True:
            angle, distance = rng.uniform(-np.pi, np.pi), rng.uniform(*self.task.waypoint_distance_m)
            target = position_xy + distance * np.array([np.cos(angle), np.sin(angle)])
            if np.all(np.abs(target) <= limit):
                break
        self.waypoint = target
        self.command = _unit_command(target - position_xy)

    def _follow_waypoint(self):
        position_xy = np.asarray(p.getBasePositionAndOrientation(self.robot, physicsClientId=self.client)[0][:2])
        if np.linalg.norm(self.waypoint - position_xy) < self.task.waypoint_radius_m:
            self._next_waypoint(position_xy, self.np_random)
        else:
            self.command = _unit_command(self.waypoint - position_xy)

    def set_command(self, direction):
        """The operator's joystick: a new commanded rolling direction (any non-zero 2-vector)."""
        self.command = _unit_command(direction)

    def state(self):
        """World position, orientation (x, y, z, w), linear and angular velocity of the shell; motor angle and velocity."""
        cid = self.client
        position, quat = p.getBasePositionAndOrientation(self.robot, physicsClientId=cid)
        linear, angular = p.getBaseVelocity(self.robot, physicsClientId=cid)
        motor_angle, motor_velocity = p.getJointState(self.robot, 0, physicsClientId=cid)[:2]
        return position, quat, linear, angular, motor_angle, motor_velocity

    def _frame(self):
        self._state = position, quat, linear, angular, motor_angle, motor_velocity = self.state()
        self._rotation = rotation_matrix(quat)
        gyro_body = self._rotation.T @ np.asarray(angular)
        return observation_frame(self.last_action, self.command, quat, gyro_body, motor_angle, motor_velocity)

    def _observation(self):
        return np.concatenate(self.history).astype(np.float32)

    def _info(self, terms):
        position, _, linear, _, motor_angle, motor_velocity = self._state
        return {"reward_terms": terms, "command": self.command.copy(), "position": np.array(position),
                "velocity": np.array(linear), "motor_angle": motor_angle, "gain": self.gain}

    def step(self, action):
        action = np.asarray(action, dtype=float).reshape(-1)
        if action.shape != (1,) or not np.all(np.isfinite(action)):
            raise ValueError(f"action {action!r} must be one finite value in [-1, 1]")
        a = float(np.clip(action[0], -1.0, 1.0))
        task = self.task
        if task.coast_steps and self.steps % task.coast_period < task.coast_steps:
            a = 0.0                                            # forced coasting, as the authors trained
        target = a * ACTION_SCALE_RAD_S
        self._drive(lambda velocity: motor_torque(self.params, target, velocity, self.gain), self.substeps)
        self.steps += 1
        if self.next_command_step is not None and self.steps >= self.next_command_step:
            angle = self.np_random.uniform(-np.pi, np.pi)
            self.command = np.array([np.cos(angle), np.sin(angle)])
            self.next_command_step = self._command_interval(self.np_random)
        if self.waypoint is not None:
            self._follow_waypoint()
        previous_action, previous_motor_velocity = self.last_action, self.last_motor_velocity
        self.last_action = a
        frame = self._frame()
        position, quat, linear, angular, motor_angle, motor_velocity = self._state
        self.last_motor_velocity = motor_velocity
        reason = self._blown_up(position, quat, linear, angular)
        if reason:
            info = self._info({})
            info["reason"] = reason
            self.history = [np.zeros(len(OBS_SPEC))] * OBS_HISTORY
            return self._observation(), 0.0, True, False, info
        self._keep_on_terrain(position, quat, linear, angular)
        self.history = [frame] + self.history[:-1]
        w_roll = float(self._rotation[:, 2] @ np.asarray(angular))
        terms = reward_terms(np.asarray(linear[:2]), self.command, a, previous_action, motor_velocity,
                             previous_motor_velocity, w_roll, task.reward_weights, self.params.control_period_s)
        if self.render_mode == "human":
            p.resetDebugVisualizerCamera(0.6, 0, -35, position, physicsClientId=cid)
        return self._observation(), float(sum(terms.values())), False, False, self._info(terms)

    def _drive(self, torque_at, substeps):
        """The only actuator: each physics step, the motor torque at the joint's current speed, then step."""
        cid, robot = self.client, self.robot
        for _ in range(substeps):
            velocity = p.getJointState(robot, 0, physicsClientId=cid)[1]
            p.setJointMotorControl2(robot, 0, p.TORQUE_CONTROL, force=torque_at(velocity), physicsClientId=cid)
            p.stepSimulation(physicsClientId=cid)

    def apply_volts(self, volts: float, steps: int = 1):
        """Open-loop voltage on the motor (bypassing the velocity loop) for steps control periods: the jump."""
        if not math.isfinite(volts):
            raise ValueError(f"volts={volts!r} must be finite (it is clipped to +-{self.params.voltage_limit_v} V)")
        self._drive(lambda velocity: volts_torque(self.params, volts, velocity), steps * self.substeps)
        self._state = self.state()

    def contacts(self) -> int:
        """Contact points between the shell and the ground now."""
        return len(p.getContactPoints(self.robot, self.ground, physicsClientId=self.client))

    def clearance_m(self) -> float:
        """Height of the shell's lowest point above flat ground (the collision hull's lowest vertex)."""
        position, quat = p.getBasePositionAndOrientation(self.robot, physicsClientId=self.client)
        rotation = rotation_matrix(quat)
        offset = rotation @ self.com_shift_m                # the base pose is the centre of mass's
        lowest = (self.collision_mesh.vertices @ rotation.T)[:, 2].min()
        return position[2] - offset[2] + lowest - self.ground_offset_m

    def _blown_up(self, position, quat, linear, angular):
        if not all(map(math.isfinite, (*position, *quat, *linear, *angular))):
            return "non-finite state"
        if abs(position[2] - self.ground_offset_m) > 2.0 or math.hypot(position[0], position[1]) > 100.0:
            return "left the world"
        if math.hypot(*angular) > 500.0:
            return "angular velocity above 500 rad/s"
        return ""

    def _keep_on_terrain(self, position, quat, linear, angular):
        """Rough terrain: a robot within 0.3 m of the edge is put back near the centre, with its pose and velocity."""
        half = 0.5 * self.task.terrain_size_m - 0.3
        if self.task.terrain == "rough" and max(abs(position[0]), abs(position[1])) > half:
            lift = self.task.terrain_height_m[1] - self.task.terrain_height_m[0] + 0.002
            p.resetBasePositionAndOrientation(self.robot, [0, 0, position[2] + lift], quat, physicsClientId=self.client)
            p.resetBaseVelocity(self.robot, linear, angular, physicsClientId=self.client)

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        position = self._state[0]
        view = p.computeViewMatrixFromYawPitchRoll(position, 0.8, 30, -30, 0, 2, physicsClientId=self.client)
        projection = p.computeProjectionMatrixFOV(50, 4 / 3, 0.05, 20, physicsClientId=self.client)
        _, _, rgba, _, _ = p.getCameraImage(320, 240, view, projection, renderer=p.ER_TINY_RENDERER,
                                            physicsClientId=self.client)
        return np.asarray(rgba, dtype=np.uint8).reshape(240, 320, 4)[:, :, :3]

    def close(self):
        if not self._closed:
            p.disconnect(physicsClientId=self.client)
            self._closed = True


def _quat_from_matrix(rotation) -> list:
    w = math.sqrt(max(0.0, 1 + rotation[0, 0] + rotation[1, 1] + rotation[2, 2])) / 2
    x = math.copysign(math.sqrt(max(0.0, 1 + rotation[0, 0] - rotation[1, 1] - rotation[2, 2])) / 2,
                      rotation[2, 1] - rotation[1, 2])
    y = math.copysign(math.sqrt(max(0.0, 1 - rotation[0, 0] + rotation[1, 1] - rotation[2, 2])) / 2,
                      rotation[0, 2] - rotation[2, 0])
    z = math.copysign(math.sqrt(max(0.0, 1 - rotation[0, 0] - rotation[1, 1] + rotation[2, 2])) / 2,
                      rotation[1, 0] - rotation[0, 1])
    return [x, y, z, w]


def reward_terms(velocity_xy, command, action, previous_action, motor_velocity, previous_motor_velocity,
                 w_roll, weights, dt) -> dict:
    """The authors' reward terms (facts sheet), each weight x term x control period."""
    along = float(velocity_xy @ command)
    across = float(velocity_xy @ np.array([-command[1], command[0]]))
    rolling = min(abs(w_roll), 1.0)
    raw = {"direction": min(along, 0.5), "misalignment": abs(across), "regularise": math.exp(-4 * action ** 2),
           "action_rate": (action - previous_action) ** 2 * rolling,
           "motor_velocity_rate": (motor_velocity - previous_motor_velocity) ** 2 * rolling,
           "keep_rolling": rolling}
    return {name: weights[name] * value * dt for name, value in raw.items()}


def projection_error(obs) -> np.ndarray:
    """wrap(theta - q) in [-pi, pi) from a batch of observations (B, OBS_SIZE), newest frame: the angle the
    pendulum must still turn to reach the projection angle (theta unwrapped to the nearest rotation)."""
    obs, col = np.atleast_2d(obs), OBS_INDEX
    motor = np.arctan2(obs[:, col["sin_motor_angle"]], obs[:, col["cos_motor_angle"]])                     # (B,)
    theta = np.arctan2(obs[:, col["sin_projection_angle"]], obs[:, col["cos_projection_angle"]])            # (B,)
    return np.remainder(theta - motor + np.pi, 2 * np.pi) - np.pi


class ProjectionController:
    """Paper eq. 1-2 tracked by a PD loop on the angle error, as a target motor velocity.

    From the observation alone: e = wrap(theta - q) (theta unwrapped to the nearest rotation of the motor),
    action = (kp e + kd de/dt) / 21 rad/s, clipped to [-1, 1]."""

    def __init__(self, kp_rad_s_per_rad: float = 20.0, kd_rad_s_per_rad_s: float = 0.0, dt_s: float = 0.012):
        self.kp, self.kd, self.dt = kp_rad_s_per_rad, kd_rad_s_per_rad_s, dt_s
        self.reset()

    def reset(self):
        self.previous_error = None

    def __call__(self, obs) -> np.ndarray:
        error = float(projection_error(np.asarray(obs, dtype=float))[0])
        rate = 0.0 if self.previous_error is None else math.remainder(error - self.previous_error, 2 * math.pi) / self.dt
        self.previous_error = error
        target = self.kp * error + self.kd * rate
        return np.array([np.clip(target / ACTION_SCALE_RAD_S, -1.0, 1.0)], dtype=np.float32)


def evaluate_tracking(controller, episodes: int = 10, seed: int = 50_001, terrain: str = "rough",
                      randomize: bool = True, settle_s: float = 1.0, episode_s: float = 10.0,
                      params: RockParams | None = None) -> dict:
    """The held-out score: episodes of random commands (resampled every 3-5 s), no forced coasting.

    After settle_s following each new command: mean velocity along the command (m/s), mean absolute heading
    error of the velocity (deg, over samples moving faster than 2 cm/s), and the fraction of samples whose
    velocity is within 30 deg of the command (a stopped robot is not). Per-episode means too, so that two
    controllers on the same seeds can be compared episode by episode (examples/compare.py)."""
    env = RockEnv(params=params, terrain=terrain, randomize=randomize, coast_steps=0, episode_s=episode_s)
    along, heading, within, moving, per_episode, per_episode_heading = [], [], [], [], [], []
    try:
        for episode in range(episodes):
            first, first_heading = len(along), len(heading)
            obs, info = env.reset(seed=seed + episode)
            if hasattr(controller, "reset"):
                controller.reset()
            command, since = info["command"], 0.0
            for _ in range(int(round(episode_s / env.params.control_period_s))):
                obs, _, terminated, truncated, info = env.step(controller(obs))
                if terminated:
                    break
                since = 0.0 if not np.array_equal(info["command"], command) else since + env.params.control_period_s
                command = info["command"]
                if since < settle_s:
                    continue
                v = info["velocity"][:2]
                speed = float(np.linalg.norm(v))
                angle = math.degrees(abs(math.atan2(v[0] * command[1] - v[1] * command[0], v @ command)))
                along.append(float(v @ command))
                within.append(speed > 0.02 and angle <= 30.0)
                moving.append(speed > 0.02)
                if speed > 0.02:
                    heading.append(angle)
            per_episode.append(float(np.mean(along[first:])) if len(along) > first else 0.0)
            per_episode_heading.append(float(np.mean(heading[first_heading:])) if len(heading) > first_heading
                                       else float("nan"))
    finally:
        env.close()
    return {"velocity_along_m_s": float(np.mean(along)), "heading_error_deg": float(np.mean(heading)),
            "velocity_along_standard_error": float(np.std(per_episode) / np.sqrt(max(1, len(per_episode) - 1))),
            "within_30deg": float(np.mean(within)), "moving_fraction": float(np.mean(moving)),
            "per_episode_velocity_along_m_s": per_episode, "per_episode_heading_error_deg": per_episode_heading,
            "samples": len(along), "episodes": episodes, "terrain": terrain, "randomize": randomize}


if "Rock-v0" not in gymnasium.registry:
    gymnasium.register("Rock-v0", entry_point=RockEnv, max_episode_steps=int(round(10.0 / 0.012)))
