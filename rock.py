"""ROCK in PyBullet as a Gymnasium environment.

    python -c "import rock; e = rock.RockEnv(coast_steps=0); e.reset(seed=0); print(e.step([1])[4])"

The robot on paper is robot.py; here the shell of shell.py is the base body and the pendulum one
link on a revolute joint about the motor axis (z), its centre of mass pendulum_offset_m along the
link's x. The only actuator is the authors' motor model (robot.motor_torque), applied as a torque
every physics step (drive); PyBullet's own joint motor is switched off.
"""
from dataclasses import replace
import math
import os
import sys

import gymnasium
import numpy as np
import pybullet as p

import robot
import shell


class RockEnv(gymnasium.Env):
    """Observation: robot.OBS_SIZE values in [-1, 1]; action: target motor velocity / 21 rad/s."""
    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 83}

    def __init__(self, render_mode=None, params: robot.RockParams | None = None,
                 task: robot.TaskConfig | None = None, **task_kw):  # task_kw: TaskConfig fields
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ValueError(f"render_mode={render_mode!r} must be None or one of "
                             f"{self.metadata['render_modes']}")
        display = _display_available()
        if render_mode == "human" and not display:  # else PyBullet's GUI ends the whole process
            raise RuntimeError(f"render_mode='human' needs a display (DISPLAY="
                               f"{os.environ.get('DISPLAY')!r} is not reachable); use 'rgb_array'")
        if not display:                   # so that check_env does not try the GUI headless
            self.metadata = {**self.metadata, "render_modes": ["rgb_array"]}
        self.params = prm = params or robot.RockParams()
        self.task, self.render_mode = replace(task or robot.TaskConfig(), **task_kw), render_mode
        self.substeps, self.max_steps = prm.substeps(), robot.episode_steps(self.task, prm)
        self.action_space = gymnasium.spaces.Box(-1.0, 1.0, (1,), np.float32)
        self.observation_space = gymnasium.spaces.Box(-1.0, 1.0, (robot.OBS_SIZE,), np.float32)
        self.mesh = shell.make_shell(prm.shape)
        wall = shell.mass_properties(self.mesh, prm.shell_wall_mass_kg, prm.shape.wall_m)
        core = 0.4 * prm.core_mass_kg * prm.core_radius_m ** 2
        self.shell_inertia = np.diag(wall["inertia_kg_m2"]) + core      # off-diagonals are < 1e-7
        self.pendulum_inertia = 0.4 * prm.pendulum_mass_kg * prm.pendulum_radius_m ** 2
        self.client = cid = p.connect(p.GUI if render_mode == "human" else p.DIRECT)
        p.setGravity(0, 0, -9.81, physicsClientId=cid)
        p.setPhysicsEngineParameter(fixedTimeStep=prm.physics_dt_s, numSubSteps=1,
                                    physicsClientId=cid)
        around, rings = prm.collision_resolution
        self.collision_mesh = shell.make_shell(replace(prm.shape, n_around=around, n_rings=rings))
        self.shell_shape = p.createCollisionShape(         # a vertex list becomes its convex hull
            p.GEOM_MESH, vertices=self.collision_mesh.vertices.tolist(), physicsClientId=cid)
        self.shell_visual = -1 if render_mode is None else p.createVisualShape(
            p.GEOM_MESH, vertices=self.mesh.vertices.tolist(),
            indices=self.mesh.faces.reshape(-1).tolist(), rgbaColor=[0.9, 0.6, 0.2, 1],
            physicsClientId=cid)
        self.ground = self.robot = self.terrain_shape = self._state = None
        self.ground_offset_m, self._closed = 0.0, False

    def _build_ground(self):
        cid, task = self.client, self.task
        if task.terrain == "flat":
            shape = p.createCollisionShape(p.GEOM_PLANE, physicsClientId=cid)
            self.ground = p.createMultiBody(0, shape, physicsClientId=cid)
        else:
            n = int(round(task.terrain_size_m / 0.1)) + 1
            heights = self.np_random.uniform(*task.terrain_height_m, size=(n, n))
            self.ground_offset_m = 0.5 * (heights.min() + heights.max())
            first = self.terrain_shape is None      # one height field, reused: new ones leak
            if first:     # PyBullet keeps a field centred on its first heights' mid-range: shift
                self.terrain_centre_m = self.ground_offset_m     # the new heights to that centre
            shifted = heights if first else heights - self.ground_offset_m + self.terrain_centre_m
            reuse = {} if first else {"replaceHeightfieldIndex": self.terrain_shape}
            self.terrain_shape = p.createCollisionShape(
                p.GEOM_HEIGHTFIELD, meshScale=[0.1, 0.1, 1.0],
                heightfieldData=shifted.reshape(-1).tolist(), numHeightfieldRows=n,
                numHeightfieldColumns=n, physicsClientId=cid, **reuse)
            if first:
                self.ground = p.createMultiBody(0, self.terrain_shape, physicsClientId=cid)
            p.resetBasePositionAndOrientation(self.ground, [0, 0, self.ground_offset_m],
                                              [0, 0, 0, 1], physicsClientId=cid)
        p.changeDynamics(self.ground, -1, lateralFriction=1.0, physicsClientId=cid)

    def _build_robot(self, rng):
        cid, prm = self.client, self.params
        if self.robot is not None:
            p.removeBody(self.robot, physicsClientId=cid)
        mass = np.array([prm.shell_wall_mass_kg + prm.core_mass_kg, prm.pendulum_mass_kg])
        com_shift, delay = np.zeros((2, 3)), prm.action_delay_s
        friction, self.gain = prm.lateral_friction, prm.velocity_gain_v_per_rad_s
        if self.task.randomize:
            mass = np.maximum(mass + rng.normal(0, 0.030, 2), 0.5 * mass)
            com_shift = np.clip(rng.normal(0, 0.01, (2, 3)), -0.02, 0.02)
            friction, self.gain = rng.uniform(0.1, 1.0), rng.uniform(2.0, 4.0)
            if prm.firmware_loop:             # drawn last: the other draws stay as they were
                delay *= rng.uniform(0.5, 2.0)
        pendulum_com = np.array([prm.pendulum_offset_m, 0, 0]) + com_shift[1]
        self.robot = p.createMultiBody(  # the shell, and the pendulum on a revolute joint about z
            baseMass=mass[0], baseCollisionShapeIndex=self.shell_shape,
            baseVisualShapeIndex=self.shell_visual, baseInertialFramePosition=com_shift[0].tolist(),
            linkMasses=[mass[1]], linkCollisionShapeIndices=[-1], linkVisualShapeIndices=[-1],
            linkPositions=[[0, 0, 0]], linkOrientations=[[0, 0, 0, 1]],
            linkInertialFramePositions=[pendulum_com.tolist()],
            linkInertialFrameOrientations=[[0, 0, 0, 1]], linkParentIndices=[0],
            linkJointTypes=[p.JOINT_REVOLUTE], linkJointAxis=[[0, 0, 1]], physicsClientId=cid)
        p.changeDynamics(self.robot, -1, lateralFriction=friction, linearDamping=0.0,
                         angularDamping=0.0, localInertiaDiagonal=self.shell_inertia.tolist(),
                         physicsClientId=cid)
        # PyBullet's joint-speed clamp (100 rad/s) is kept: docs/DESIGN.md, jumping, says why.
        p.changeDynamics(self.robot, 0, jointDamping=0.0, linearDamping=0.0, angularDamping=0.0,
                         localInertiaDiagonal=[self.pendulum_inertia] * 3, physicsClientId=cid)
        p.setJointMotorControl2(self.robot, 0, p.VELOCITY_CONTROL, force=0.0, physicsClientId=cid)
        self.delay_substeps = min(int(round(delay / prm.physics_dt_s)), prm.substeps())
        self.com_shift_m = com_shift[0]

    def _random_pose(self, rng, position_xy, yaw=None):
        """Random pose on its side, leaned 0..max_lean_deg; yaw (rad) sets the rolling direction."""
        roll = shell.rotation([0, 0, 1], rng.uniform(0, 2 * np.pi))
        side = shell.rotation([1, 0, 0], -np.pi / 2) @ roll  # on its side: motor axis horizontal
        yaw = rng.uniform(0, 2 * np.pi) if yaw is None else float(yaw)
        heading = shell.rotation([0, 0, 1], yaw)            # motor axis (-sin yaw, cos yaw, 0)
        lean_axis = heading @ np.array([1.0, 0, 0])         # horizontal
        lean = shell.rotation(lean_axis, np.radians(rng.uniform(0, self.task.max_lean_deg)))
        rotation = lean @ heading @ side
        lowest = -(self.collision_mesh.vertices @ rotation.T)[:, 2].min()
        rough = self.task.terrain_height_m[1] if self.task.terrain == "rough" else 0.0
        position = [position_xy[0], position_xy[1], self.ground_offset_m + rough + lowest + 0.002]
        return position, robot.quat_from_matrix(rotation)

    def reset(self, *, seed=None, options=None):
        if self._closed:
            raise RuntimeError("RockEnv.reset() after close(): make a new RockEnv")
        super().reset(seed=seed)
        options = _reset_options(options)                          # checked before any work
        rng, cid = self.np_random, self.client
        if self.ground is None or self.task.terrain == "rough":
            self._build_ground()
        self._build_robot(rng)
        position, quat = self._random_pose(rng, options.get("position", (0.0, 0.0)),
                                           options.get("yaw"))
        p.resetBasePositionAndOrientation(self.robot, position, quat, physicsClientId=cid)
        p.resetBaseVelocity(self.robot, [0, 0, 0], [0, 0, 0], physicsClientId=cid)
        motor_angle = options.get("motor_angle", rng.uniform(-np.pi, np.pi))
        p.resetJointState(self.robot, 0, float(motor_angle), 0.0, physicsClientId=cid)
        self.deflection, self.direction, self.centred = 1.0, np.array([1.0, 0.0]), False
        if "command" not in options:
            angle = rng.uniform(-np.pi, np.pi)
            self.direction = np.array([np.cos(angle), np.sin(angle)])
        else:                                     # a centred stick at reset: coast, facing +x
            self.set_command(options["command"])
        self.steps, self.last_action, self.last_motor_velocity, self.volts = 0, 0.0, 0.0, 0.0
        self.next_command_step, self.waypoint, self.tape = self._command_interval(rng), None, None
        if self.task.command_mode == "tape" and "command" not in options:
            self.tape = np.asarray(position[:2]), self.direction
        if self.task.command_mode == "waypoints" and "command" not in options:
            self._next_waypoint(np.asarray(position[:2]), rng)
            self.next_command_step = None
        self.mean_velocity, self.coast_phase = np.zeros(2), 0  # drawn last: earlier draws unchanged
        if self.task.coast_steps and self.task.coast_random_phase:
            self.coast_phase = int(rng.integers(self.task.coast_period))
        if "command" not in options:
            self._draw_deflection(rng)
        self._state = self.state()
        frame = self._frame(self._state, robot.rotation_matrix(self._state.quat))
        self.history = [frame] * robot.OBS_HISTORY
        return self._observation(), self._info({}, self.direction, self.deflection)

    @property
    def command(self) -> np.ndarray:
        """The command the policy sees (paper Table 1): the direction x the stick's deflection."""
        return self.deflection * self.direction

    def _draw_deflection(self, rng):
        """A new deflection from stick_range (low == high: no draw, the stream stays as it was)."""
        low, high = self.task.stick_range
        self.deflection = float(rng.uniform(low, high)) if low < high else float(low)

    def _command_interval(self, rng):
        """The step of the next random direction (None: the command is kept)."""
        if self.task.command_period_s is None:
            return None
        return self.steps + int(round(rng.uniform(*self.task.command_period_s)
                                      / self.params.control_period_s))

    def _next_waypoint(self, position_xy, rng, attempts=1000):
        """A target waypoint_distance_m away in a random direction, 0.5 m inside the edge."""
        limit, distances = self.task.terrain_size_m / 2 - 0.5, self.task.waypoint_distance_m
        for _ in range(attempts):
            angle, distance = rng.uniform(-np.pi, np.pi), rng.uniform(*distances)
            target = position_xy + distance * np.array([np.cos(angle), np.sin(angle)])
            if np.all(np.abs(target) <= limit):
                self.waypoint, self.direction = target, robot.unit_command(target - position_xy)
                return
        raise ValueError(f"no waypoint {distances} m from {position_xy.round(2)} fits within "
                         f"+-{limit} m (terrain_size_m={self.task.terrain_size_m}) in {attempts} "
                         "tries; use shorter waypoint_distance_m or a larger terrain")

    def _update_command(self):
        """The operator after a step: a new direction when its time is up; tape or waypoint."""
        if self.next_command_step is not None and self.steps >= self.next_command_step:
            self._new_direction()
        if self.tape is not None or self.waypoint is not None:
            xy = np.asarray(p.getBasePositionAndOrientation(self.robot,
                                                            physicsClientId=self.client)[0][:2])
            self._follow_tape(xy) if self.tape is not None else self._follow_waypoint(xy)

    def _new_direction(self):
        """A random direction and deflection (in tape mode a new tape laid from the robot)."""
        angle = self.np_random.uniform(-np.pi, np.pi)
        self.direction = np.array([np.cos(angle), np.sin(angle)])
        self.next_command_step = self._command_interval(self.np_random)
        self._draw_deflection(self.np_random)
        if self.tape is not None:
            self.tape = np.array(self._state.position[:2]), self.direction

    def _follow_tape(self, position_xy):
        """Towards the point tape_lookahead_m beyond the robot's on the tape."""
        start, along = self.tape
        ahead = (position_xy - start) @ along + self.task.tape_lookahead_m
        self.direction = robot.unit_command(start + ahead * along - position_xy)

    def _follow_waypoint(self, position_xy):
        """Towards the waypoint; within waypoint_radius_m of it, a new one and a new deflection."""
        if np.linalg.norm(self.waypoint - position_xy) < self.task.waypoint_radius_m:
            self._next_waypoint(position_xy, self.np_random)
            self._draw_deflection(self.np_random)
        else:
            self.direction = robot.unit_command(self.waypoint - position_xy)

    def set_command(self, vector):
        """The stick (robot.stick), as robot.stick_command reads it (docs/concepts/the_stick.md)."""
        command = robot.stick_command(vector)
        self.centred = command is None      # dead zone: action 0, the last command kept
        if command is not None:
            self.deflection = float(np.hypot(*command))
            self.direction = command / self.deflection

    def state(self) -> robot.State:
        """The simulator's state now (see robot.State)."""
        cid = self.client
        position, quat = p.getBasePositionAndOrientation(self.robot, physicsClientId=cid)
        linear, angular = p.getBaseVelocity(self.robot, physicsClientId=cid)
        motor_angle, motor_velocity = p.getJointState(self.robot, 0, physicsClientId=cid)[:2]
        return robot.State(position, quat, linear, angular, motor_angle, motor_velocity)

    def _frame(self, state: robot.State, rotation) -> np.ndarray:
        """One observation frame of state; rotation = robot.rotation_matrix(state.quat)."""
        gyro_body = rotation.T @ np.asarray(state.angular)
        return robot.observation_frame(self.last_action, self.command, state.quat, gyro_body,
                                       state.motor_angle, state.motor_velocity)

    def _observation(self):
        return np.concatenate(self.history).astype(np.float32)                      # (45,)

    def _info(self, terms, direction, deflection, coasting=False):
        """The unit direction and length the step's action saw; coasting: its sample did nothing."""
        s = self._state
        return {"reward_terms": terms, "command": direction.copy(), "deflection": deflection,
                "position": np.array(s.position), "velocity": np.array(s.linear),
                "motor_angle": s.motor_angle, "gain": self.gain, "coasting": coasting}

    def step(self, action):
        """Actuate, update the command, observe, reward what the action saw, check termination."""
        if self._closed or self._state is None:
            raise RuntimeError("RockEnv.step() after close() or before reset(): reset() first "
                               "(after close(), on a new RockEnv)")
        action = np.asarray(action, dtype=float).reshape(-1)
        if action.shape != (1,) or not np.all(np.isfinite(action)):
            raise ValueError(f"action {action!r} must be one finite value in [-1, 1]")
        coasting = self._coasting()
        a = 0.0 if coasting else float(np.clip(action[0], -1.0, 1.0))
        self._actuate(a)
        self.steps += 1
        seen, seen_deflection, seen_tape = self.direction, self.deflection, self.tape
        self._update_command()
        previous_action, previous_motor_velocity = self.last_action, self.last_motor_velocity
        self.last_action = a
        self._state = state = self.state()
        self.last_motor_velocity = state.motor_velocity
        truncated, reason = self._truncated(), self._terminated(state)
        if reason:
            self.history = [np.zeros(len(robot.OBS_SPEC))] * robot.OBS_HISTORY
            info = {**self._info({}, seen, seen_deflection, coasting), "reason": reason}
            return self._observation(), 0.0, True, False, info
        rotation = robot.rotation_matrix(state.quat)                 # body-to-world, once a step
        self._observe(state, rotation)
        self._keep_on_terrain(state)
        terms = self._reward(state, rotation, seen, seen_tape, a, previous_action,
                             previous_motor_velocity)
        if self.render_mode == "human":
            p.resetDebugVisualizerCamera(0.6, 0, -35, state.position, physicsClientId=self.client)
        return (self._observation(), float(sum(terms.values())), False, truncated,
                self._info(terms, seen, seen_deflection, coasting))

    def _coasting(self) -> bool:
        """The action is forced to 0: a centred stick, or the authors' coasting schedule."""
        task = self.task
        return self.centred or bool(task.coast_steps and (self.steps + self.coast_phase)
                                    % task.coast_period < task.coast_steps)

    def _actuate(self, a):
        """One control period of the motor at target velocity a x robot.ACTION_SCALE_RAD_S."""
        target = a * robot.ACTION_SCALE_RAD_S
        if self.params.firmware_loop:       # V from the speed sensed at the step's start, late
            old, self.volts = self.volts, self.gain * (target - self.last_motor_velocity)
            self.drive(lambda w: robot.volts_torque(self.params, old, w), self.delay_substeps)
            self.drive(lambda w: robot.volts_torque(self.params, self.volts, w),
                        self.substeps - self.delay_substeps)
        else:
            self.drive(lambda w: robot.motor_torque(self.params, target, w, self.gain),
                       self.substeps)

    def _observe(self, state: robot.State, rotation):
        self.history = [self._frame(state, rotation)] + self.history[:-1]

    def _reward(self, state: robot.State, rotation, command, tape, action, previous_action,
                previous_motor_velocity) -> dict:
        """robot.reward_terms of the step that led to state, against the command it saw."""
        velocity, dt = np.asarray(state.linear[:2]), self.params.control_period_s
        self.mean_velocity += min(1.0, dt / robot.DRIFT_TIME_S) * (velocity - self.mean_velocity)
        w_roll = float(rotation[:, 2] @ np.asarray(state.angular))
        off = np.linalg.det([tape[1], state.position[:2] - tape[0]]) if tape is not None else 0.0
        return robot.reward_terms(velocity, command, action, previous_action, state.motor_velocity,
                                  previous_motor_velocity, w_roll, self.task.reward_weights, dt,
                                  self.mean_velocity, float(off))

    def _terminated(self, state: robot.State) -> str:
        """Why the episode must end now (the simulation blew up), or "" to go on."""
        values = (*state.position, *state.quat, *state.linear, *state.angular)
        if not all(map(math.isfinite, values)):
            return "non-finite state"
        x, y, z = state.position
        if abs(z - self.ground_offset_m) > 2.0 or math.hypot(x, y) > 100.0:
            return "left the world"
        if math.hypot(*state.angular) > 500.0:
            return "angular velocity above 500 rad/s"
        return ""

    def _truncated(self) -> bool:
        return self.steps >= self.max_steps

    def drive(self, torque_at, substeps):
        """The only actuator: each physics step, torque_at(joint speed) on the motor; sitl's too."""
        cid, body = self.client, self.robot
        for _ in range(substeps):
            velocity = p.getJointState(body, 0, physicsClientId=cid)[1]
            p.setJointMotorControl2(body, 0, p.TORQUE_CONTROL, force=torque_at(velocity),
                                    physicsClientId=cid)
            p.stepSimulation(physicsClientId=cid)

    def apply_volts(self, volts: float, steps: int = 1):
        """Open-loop volts on the motor (no velocity loop) for steps control periods: the jump."""
        if not math.isfinite(volts):
            raise ValueError(f"volts={volts!r} must be finite (clipped to the voltage limit)")
        self.drive(lambda w: robot.volts_torque(self.params, volts, w), steps * self.substeps)
        self._state = self.state()

    def _keep_on_terrain(self, state: robot.State):
        """Rough terrain: a robot within 0.3 m of the edge is put back at the centre, as it was."""
        half = 0.5 * self.task.terrain_size_m - 0.3
        x, y, z = state.position
        if self.task.terrain == "rough" and max(abs(x), abs(y)) > half:
            lift = self.task.terrain_height_m[1] - self.task.terrain_height_m[0] + 0.002
            p.resetBasePositionAndOrientation(self.robot, [0, 0, z + lift], state.quat,
                                              physicsClientId=self.client)
            p.resetBaseVelocity(self.robot, state.linear, state.angular,
                                physicsClientId=self.client)

    def render(self):
        if self._state is None:
            raise RuntimeError("RockEnv.render() before reset(): call reset() first")
        cid = self.client
        if self.render_mode != "rgb_array":
            return None
        view = p.computeViewMatrixFromYawPitchRoll(self._state.position, 0.8, 30, -30, 0, 2,
                                                   physicsClientId=cid)
        projection = p.computeProjectionMatrixFOV(50, 4 / 3, 0.05, 20, physicsClientId=cid)
        _, _, rgba, _, _ = p.getCameraImage(320, 240, view, projection, renderer=p.ER_TINY_RENDERER,
                                            physicsClientId=cid)
        return np.asarray(rgba, dtype=np.uint8).reshape(240, 320, 4)[:, :, :3]

    def close(self):
        if not self._closed:
            p.disconnect(physicsClientId=self.client)
            self._closed = True


def _reset_options(options) -> dict:
    """reset's options checked: position (finite x, y, m), yaw, motor_angle (rad), stick."""
    options, allowed = dict(options or {}), {"command", "position", "motor_angle", "yaw"}
    if set(options) - allowed:
        raise ValueError(f"unknown reset options {sorted(set(options) - allowed)}; allowed: "
                         f"{sorted(allowed)}")
    xy = np.asarray(options.get("position", (0.0, 0.0)), dtype=float).reshape(-1)
    if xy.shape != (2,) or not np.all(np.isfinite(xy)):
        raise ValueError(f"reset position {options['position']!r} must be a finite (x, y) in m")
    for name in ("yaw", "motor_angle"):
        if name in options and not (isinstance(options[name], (int, float, np.number))
                                    and math.isfinite(options[name])):
            raise ValueError(f"reset {name}={options[name]!r} must be a finite angle in radians")
    if "command" in options:
        robot.stick_command(options["command"])
    return options


def _display_available() -> bool:
    """True if DISPLAY names a local X server whose socket exists (or a remote one: not checked)."""
    if not sys.platform.startswith("linux"):
        return True
    host, _, number = os.environ.get("DISPLAY", "").partition(":")
    socket = f"/tmp/.X11-unix/X{number.split('.')[0]}"
    return bool(number) and (bool(host) or os.path.exists(socket))


if "Rock-v0" not in gymnasium.registry:
    gymnasium.register("Rock-v0", entry_point=RockEnv, max_episode_steps=robot.episode_steps(
        robot.TaskConfig(), robot.RockParams()))
