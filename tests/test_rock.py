import math
import os
import sys
import warnings

import gymnasium
import numpy as np
import pybullet as p
import pytest

import robot
import rock
import train
from examples import compare



def quat_about(axis, angle):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    return [*(axis * math.sin(angle / 2)), math.cos(angle / 2)]


def test_projection_angle_hand_poses():
    upright = [0, 0, 0, 1]                       # u = x, v = y, w = z
    assert robot.projection_angle(upright, (1, 0)) == pytest.approx(0.0)
    assert robot.projection_angle(upright, (0, 1)) == pytest.approx(math.pi / 2)
    assert robot.projection_angle(upright, (-1, 0)) == pytest.approx(math.pi)
    # upside down (pi about x): u = x, v = -y, w = -z; atan2(1, 0) = pi/2, plus pi for w_z < 0
    flipped = quat_about([1, 0, 0], math.pi)
    assert robot.projection_angle(flipped, (0, 1)) == pytest.approx(1.5 * math.pi)
    # yawed 90 deg: u = y, v = -x; d = x is along -v:
    # atan2(u_x d_y - u_y d_x, v_y d_x - v_x d_y) = atan2(-1, 0)
    yawed = quat_about([0, 0, 1], math.pi / 2)
    assert robot.projection_angle(yawed, (1, 0)) == pytest.approx(-math.pi / 2)


def test_projection_angle_points_the_pendulum_along_the_command():
    rng = np.random.default_rng(0)
    checked = 0
    for _ in range(500):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        d = rng.normal(size=2)
        d /= np.linalg.norm(d)
        rotation = robot.rotation_matrix(q)
        if abs(rotation[2, 2]) < 0.05:
            continue
        theta = robot.projection_angle(q, d)
        pendulum = math.cos(theta) * rotation[:, 0] + math.sin(theta) * rotation[:, 1]
        ground = pendulum[:2]
        assert abs(ground[0] * d[1] - ground[1] * d[0]) < 1e-9          # parallel to d (eq. 1)
        assert ground @ d > 0                                           # lambda > 0
        checked += 1
    assert checked > 400


def test_projection_angle_unwraps_to_the_nearest_rotation():
    theta = robot.projection_angle([0, 0, 0, 1], (0, 1), motor_angle=10.0)
    assert abs(theta - 10.0) <= math.pi
    assert math.remainder(theta - math.pi / 2, 2 * math.pi) == pytest.approx(0.0, abs=1e-12)


def test_observation_frame_scales_clips_and_orders():
    frame = robot.observation_frame(0.5, (0.6, 0.8), [0, 0, 0, -1.0], (6.0, -30.0, 48.0), 0.3,
                                    18.75)
    names = [name for name, _ in robot.OBS_SPEC]
    value = dict(zip(names, frame))
    assert len(frame) == 15 and robot.OBS_SIZE == 45
    assert value["last_action"] == 0.5 and value["command_x"] == 0.6
    assert value["quat_w"] == 1.0                      # -q flipped to w >= 0
    assert value["gyro_w_rad_s"] == 1.0                # 48 / 24 = 2, clipped
    assert value["gyro_u_rad_s"] == pytest.approx(0.5)  # 6 / 12
    assert value["gyro_v_rad_s"] == -1.0               # -30 / 12, clipped
    assert value["motor_velocity_rad_s"] == pytest.approx(0.5)
    assert value["sin_motor_angle"] == pytest.approx(math.sin(0.3))
    theta = math.atan2(0.8, 0.6)                       # upright: theta is the command's own angle
    assert value["sin_projection_angle"] == pytest.approx(math.sin(theta))
    assert value["cos_projection_angle"] == pytest.approx(math.cos(theta))


def test_motor_model_numbers():
    params = robot.RockParams()
    assert robot.motor_torque(params, 21.0, 0.0) == pytest.approx(0.16)  # V = 42 clipped to 15
    assert robot.motor_torque(params, 5.0, 0.0) == pytest.approx(0.16 * 10 / 15)         # V = 2 x 5
    # full voltage, no-load speed
    assert robot.motor_torque(params, 300.0, 276.0) == pytest.approx(0.0, abs=1e-12)
    assert robot.motor_torque(params, 0.0, 10.0, gain=4.0) == pytest.approx(
        0.16 * (-15 / 15 - 10 / 276)
    )


def test_reward_terms_by_hand():
    weights = robot.TaskConfig().reward_weights
    terms = robot.reward_terms(
        np.array([0.3, 0.4]), np.array([1.0, 0.0]), 0.5, 0.0, 10.0, 8.0, 2.0, weights, 0.012
    )
    assert terms["direction"] == pytest.approx(100 * 0.3 * 0.012)
    assert terms["misalignment"] == pytest.approx(-50 * 0.4 * 0.012)
    assert terms["regularise"] == pytest.approx(math.exp(-1.0) * 0.012)
    assert terms["action_rate"] == pytest.approx(-0.25 * 0.012)
    assert terms["motor_velocity_rate"] == pytest.approx(-0.1 * 4.0 * 0.012)
    assert terms["keep_rolling"] == pytest.approx(3 * 0.012)
    fast = robot.reward_terms(
        np.array([2.0, 0.0]), np.array([1.0, 0.0]), 0, 0, 0, 0, 0, weights, 0.012
    )
    assert fast["direction"] == pytest.approx(100 * 0.5 * 0.012)         # capped at 0.5 m/s
    assert terms["drift"] == 0.0                                      # not the authors': off
    weights = train.reward_weights("drift=-200")
    drifting = robot.reward_terms(np.array([0.3, 0.4]), np.array([1.0, 0.0]), 0, 0, 0, 0, 0,
                                 weights, 0.012, mean_velocity_xy=np.array([0.3, -0.1]))
    assert drifting["drift"] == pytest.approx(-200 * 0.1 * 0.012)     # the averaged sideways part
    weights = train.reward_weights("heading=-30")
    for mean, expected in (((0.3, 0.0), 0.0), ((0.1, -0.1), 0.25), ((-0.2, 0.0), 1.0),
                           ((0.03, 0.0), 1.0)):        # slower than 0.05 m/s: standing still
        terms = robot.reward_terms(np.array([0.3, 0.4]), np.array([1.0, 0.0]), 0, 0, 0, 0, 0,
                                  weights, 0.012, mean_velocity_xy=np.array(mean))
        assert terms["heading"] == pytest.approx(-30 * expected * 0.012)


def test_cross_track_is_the_distance_from_the_tape():
    weights = train.reward_weights("cross_track=-100")
    for mode in ("tape", "direction"):
        env = rock.RockEnv(terrain="flat", coast_steps=0, command_mode=mode,
                           reward_weights=weights)
        try:
            env.reset(seed=2)
            first = env.tape
            for _ in range(600):                  # 7.2 s: past the first new tape (3-5 s)
                _, _, _, _, info = env.step([1.0])
            if mode == "direction":                        # no tape: the term is 0
                assert info["reward_terms"]["cross_track"] == 0.0
                continue
            start, along = env.tape
            assert not np.array_equal(start, first[0])
            offset = info["position"][:2] - start
            distance = abs(offset[0] * along[1] - offset[1] * along[0])
            assert distance > 0.005                         # it has left the tape's line
            assert info["reward_terms"]["cross_track"] == pytest.approx(-100 * distance * 0.012)
        finally:
            env.close()


def test_drift_averages_the_velocity_over_drift_time():
    env = rock.RockEnv(terrain="flat", coast_steps=0,
                       reward_weights=train.reward_weights("drift=-200"))
    try:
        env.reset(seed=2)
        mean, alpha = np.zeros(2), 0.012 / robot.DRIFT_TIME_S
        for _ in range(50):
            _, _, _, _, info = env.step([1.0])
            mean += alpha * (np.asarray(info["velocity"][:2]) - mean)
        np.testing.assert_allclose(env.mean_velocity, mean, atol=1e-12)
        normal = np.array([-info["command"][1], info["command"][0]])
        assert info["reward_terms"]["drift"] == pytest.approx(-200 * abs(mean @ normal) * 0.012)
    finally:
        env.close()


def test_same_seed_same_trajectory_and_obs_matches_state():
    trajectories = []
    for _ in range(2):
        env = rock.RockEnv(terrain="rough", randomize=True, coast_steps=0)
        obs, _ = env.reset(seed=7)
        rows = [obs]
        for k in range(60):
            obs, reward, *_ = env.step([math.sin(k / 5)])
            rows.append(obs)
        position, quat, linear, angular, motor_angle, motor_velocity = env.state()
        gyro = robot.rotation_matrix(quat).T @ np.asarray(angular)
        frame = robot.observation_frame(
            math.sin(59 / 5), env.command, quat, gyro, motor_angle, motor_velocity
        )
        assert np.allclose(obs[:15], frame, atol=1e-6)
        assert np.array_equal(obs[15:30], rows[-2][:15])                 # history: newest first
        trajectories.append(np.array(rows))
        env.close()
    assert np.array_equal(trajectories[0], trajectories[1])


def test_check_env_and_make_without_warnings():
    from gymnasium.utils.env_checker import check_env
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        env = gymnasium.make("Rock-v0")
        check_env(env.unwrapped)           # headless, the env offers rgb_array only
        env.close()
        from gymnasium.utils.passive_env_checker import env_render_passive_checker
        rendering = rock.RockEnv(render_mode="rgb_array")
        rendering.reset(seed=0)
        env_render_passive_checker(rendering)
        image = rendering.render()
        rendering.close()
    assert not [str(w.message) for w in caught]
    assert env.spec.max_episode_steps == 833
    assert image.shape == (240, 320, 3) and image.dtype == np.uint8 and image.std() > 1.0


def test_bad_inputs_raise():
    env = rock.RockEnv()
    env.reset(seed=0)
    for action in ([float("nan")], [float("inf")], [0.1, 0.2]):
        with pytest.raises(ValueError, match="action"):
            env.step(action)
    for bad, message in (((1.0, 0.5), r"length 1.118; it must be in \[0, 1.0\]"),
                         ((float("nan"), 0.0), "finite 2-vector"), ((1.0,), "finite 2-vector")):
        with pytest.raises(ValueError, match=message):
            env.set_command(bad)
        with pytest.raises(ValueError, match=message):
            env.reset(options={"command": bad})
    for options, message in (({"position": (float("nan"), 0.0)}, "finite"),
                             ({"yaw": float("inf")}, "yaw"), ({"speed": 1}, "unknown reset")):
        with pytest.raises(ValueError, match=message):
            env.reset(options=options)
    with pytest.raises(ValueError, match="45"):
        robot.ProjectionController()(np.zeros(44))
    env.step([0.0])  # still usable after the errors
    env.close()
    env.close()                                                           # twice is fine
    with pytest.raises(RuntimeError, match="after close"):
        env.step([0.0])
    with pytest.raises(ValueError, match="terrain"):
        rock.RockEnv(terrain="ice")
    with pytest.raises(ValueError, match="whole number"):
        rock.RockEnv(params=robot.RockParams(control_period_s=0.012, physics_dt_s=0.005))


def test_blow_up_ends_the_episode_with_a_reason():
    env = rock.RockEnv()
    env.reset(seed=0)
    p.resetBasePositionAndOrientation(
        env.robot, [0, 0, 5.0], [0, 0, 0, 1], physicsClientId=env.client
    )
    obs, _, terminated, _, info = env.step([0.0])
    assert terminated and info["reason"] == "left the world" and np.all(np.isfinite(obs))
    env.reset(seed=0)
    p.resetBaseVelocity(env.robot, [float("nan")] * 3, [0, 0, 0], physicsClientId=env.client)
    obs, _, terminated, _, info = env.step([0.0])
    assert terminated and info["reason"] == "non-finite state" and np.all(np.isfinite(obs))
    env.close()


def test_robot_rests_on_its_shell():
    env = rock.RockEnv(max_lean_deg=0.0, coast_steps=0)
    env.reset(seed=1)
    heights = []
    for _ in range(300):
        _, _, _, _, info = env.step([0.0])
        heights.append(info["position"][2])
    # the centre stays between the deepest dent and the pole (no sinking, no bouncing away)
    assert 0.055 < min(heights) and max(heights) < 0.0760
    assert np.linalg.norm(info["position"][:2]) < 0.5
    env.close()


def test_projection_controller_tracks_on_flat_ground():
    score = compare.evaluate_tracking(
        robot.ProjectionController(), episodes=2, seed=0, terrain="flat", randomize=False
    )
    assert score["velocity_along_m_s"] > 0.2
    assert score["heading_error_deg"] < 60
    per_episode = score["per_episode_velocity_along_m_s"]
    assert len(per_episode) == 2 and len(score["per_episode_heading_error_deg"]) == 2
    # equal-length episodes on flat ground: the sample mean is the mean of the episode means
    assert np.mean(per_episode) == pytest.approx(score["velocity_along_m_s"], rel=0.02)


def test_smoke_rectangle_projection(tmp_path):
    from examples import rectangle

    result = rectangle.run(
        "projection", "flat", seed=0, plot=True, out_dir=str(tmp_path), time_limit_s=60
    )
    assert result["completed"] and os.path.exists(result["plot"])
    assert result["mean_speed_m_s"] == pytest.approx(10.0 / result["time_s"], rel=1e-3)


def test_cross_track_by_hand():
    from examples import rectangle
    points = np.array([[0.0, -1.0], [0.0, 0.0], [2.0, -1.0], [-1.5, 1.5]])
    assert np.allclose(rectangle.cross_track_m(points), [0.0, 1.0, 0.5, 0.5])
    # corners at (+-1.5, +-1): 1.5, 0.14, exactly 0.5 and 0.6 m from the nearest one
    along = np.array([[0.0, -1.0], [1.4, -0.9], [1.0, -1.0], [0.9, -1.0]])
    assert rectangle.on_straights(along).tolist() == [True, False, False, True]


def test_smoke_benchmark():
    from examples import benchmark
    import train
    config = train.TrainConfig(num_envs=2, steps_per_env=8, num_workers=1, minibatches=2)
    result = benchmark.run(config, processes=1, repeats=1)
    assert result["rollout_s"] > 0 and result["limit_steps_per_s"] > 0
    assert 0 < result["fraction_of_limit"]
    assert result["rollout_parts_s"]["physics (stepSimulation, the workers in parallel)"] > 0
    assert result["floor_s"] > 0 and result["matmul_flops_per_s"] > 0
    import agent     # two 45-512-256-128-1 networks, 6 flops per weight, 2,048 samples, 5 epochs
    weights = 2 * (45 * 512 + 512 * 256 + 256 * 128 + 128)
    assert benchmark.update_flops(train.TrainConfig(), agent.ActorCritic()) == 6 * weights * 2048 * 5


def test_smoke_projection_demo(tmp_path):
    from examples import projection_demo
    out = projection_demo.run(plot=True, seconds=1.0, directions=2, out_dir=str(tmp_path))
    assert len(out["runs"]) == 2 and os.path.exists(out["plot"])
    assert out["runs"][0]["along_m"] > 0.1  # along its rolling direction it moves off at once


def test_waypoint_commands_point_at_the_target_and_move_on_when_reached():
    env = rock.RockEnv(terrain="flat", command_mode="waypoints", coast_steps=0)
    try:
        obs, info = env.reset(seed=4)
        target = env.waypoint.copy()
        distance = np.linalg.norm(target - info["position"][:2])
        assert 1.0 <= distance <= 3.0 and np.all(np.abs(target) <= 2.0)
        for _ in range(5):
            seen = env.command.copy()
            obs, _, _, _, info = env.step(np.array([0.5]))
            towards = (target - info["position"][:2]) / np.linalg.norm(
                target - info["position"][:2]
            )
            np.testing.assert_allclose(env.command, towards, atol=1e-9)   # the next command
            np.testing.assert_allclose(obs[1:3], towards, atol=1e-6)       # is the observed one
            np.testing.assert_array_equal(info["command"], seen)    # the step's: its action saw
        position, quat = p.getBasePositionAndOrientation(env.robot, physicsClientId=env.client)
        p.resetBasePositionAndOrientation(
            env.robot, [target[0] + 0.1, target[1], position[2]], quat, physicsClientId=env.client
        )  # within the 0.2 m radius
        obs, _, _, _, info = env.step(np.array([0.0]))
        assert not np.array_equal(env.waypoint, target)
        assert 1.0 <= np.linalg.norm(env.waypoint - info["position"][:2]) <= 3.0
        assert env.next_command_step is None  # no timed resampling as well
    finally:
        env.close()
    with pytest.raises(ValueError, match="command_mode = 'circle' must be one of"):
        rock.RockEnv(command_mode="circle")


def test_episode_s_truncates_at_the_one_time_limit():
    env = rock.RockEnv(episode_s=1.0, coast_steps=0)
    env.reset(seed=0)
    flags = [env.step([0.0])[3] for _ in range(83)]
    assert flags == [False] * 82 + [True]                      # round(1 / 0.012) = 83 steps
    assert env.max_steps == robot.episode_steps(env.task, env.params) == 83
    env.close()


def test_step_and_render_before_reset_say_so():
    env = rock.RockEnv(render_mode="rgb_array")
    with pytest.raises(RuntimeError, match="reset"):
        env.step([0.0])
    with pytest.raises(RuntimeError, match="reset"):
        env.render()
    env.close()


def test_human_render_branch_moves_the_camera(monkeypatch):
    env = rock.RockEnv(render_mode="rgb_array")
    env.reset(seed=0)
    env.render_mode = "human"                                  # the GUI branch, without a GUI
    calls = []
    monkeypatch.setattr(rock.p, "resetDebugVisualizerCamera", lambda *a, **kw: calls.append(a))
    _, _, _, _, info = env.step([0.3])
    assert len(calls) == 1 and np.allclose(calls[0][3], info["position"])
    env.close()


def test_human_render_without_a_reachable_display_raises(monkeypatch):
    monkeypatch.setenv("DISPLAY", ":987")                      # no such X server socket
    with pytest.raises(RuntimeError, match="display"):
        rock.RockEnv(render_mode="human")


def test_rough_resets_reuse_one_height_field_and_do_not_grow():
    import resource
    env = rock.RockEnv(terrain="rough")
    for k in range(50):
        env.reset(seed=k)
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    for k in range(1000):
        env.reset(seed=k)
    grown_mb = (resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before) / 1024
    assert grown_mb < 20                                       # a new field each time: over 1 GB
    env.close()


def test_tape_commands_point_ahead_on_the_tape_and_a_new_tape_is_laid_on_resampling():
    env = rock.RockEnv(terrain="flat", command_mode="tape", coast_steps=0,
                       command_period_s=(0.12, 0.12), tape_lookahead_m=0.5)
    try:
        obs, info = env.reset(seed=4)
        start, along = env.tape
        np.testing.assert_allclose(start, info["position"][:2])
        np.testing.assert_allclose(along, info["command"])      # laid along the first command
        for _ in range(5):                                      # resampled after 10 steps
            obs, _, _, _, info = env.step(np.array([1.0]))
            position = np.asarray(info["position"][:2])
            ahead = start + ((position - start) @ along + 0.5) * along
            towards = (ahead - position) / np.linalg.norm(ahead - position)
            np.testing.assert_allclose(env.command, towards, atol=1e-9)    # the next command
            np.testing.assert_allclose(obs[1:3], towards, atol=1e-6)
        for _ in range(10):
            obs, _, _, _, info = env.step(np.array([1.0]))
        assert not np.array_equal(env.tape[1], along)           # a new tape, a new direction
        assert np.linalg.norm(env.tape[0] - info["position"][:2]) < 0.05   # laid from the robot
    finally:
        env.close()


def test_impossible_waypoints_raise_instead_of_looping():
    with pytest.raises(ValueError, match="waypoint_distance_m"):
        rock.RockEnv(command_mode="waypoints", waypoint_distance_m=(10, 20))
    env = rock.RockEnv(command_mode="waypoints", waypoint_distance_m=(3.0, 3.5), terrain_size_m=5.0)
    with pytest.raises(ValueError, match="no waypoint"):
        env.reset(seed=0)                                      # 2.83 m is the farthest inside
    env.close()


@pytest.mark.parametrize(
    "field, value",
    [
        ("pendulum_mass_kg", -0.1),
        ("voltage_limit_v", -15.0),
        ("physics_dt_s", 0.0),
        ("control_period_s", float("nan")),
    ],
)
def test_bad_physical_parameters_name_the_field(field, value):
    with pytest.raises(ValueError, match=rf"RockParams\.{field} = .* outside the allowed range"):
        robot.RockParams(**{field: value})


def test_partial_reward_weights_are_refused():
    with pytest.raises(ValueError, match="needs exactly"):
        robot.TaskConfig(reward_weights={"direction": 1.0})


def test_firmware_loop_applies_the_voltage_late_and_once_per_step():
    def first_steps(**params):
        env = rock.RockEnv(params=robot.RockParams(**params), coast_steps=0, max_lean_deg=0.0)
        env.reset(seed=0, options={"motor_angle": 0.0})
        speeds = [env.step([1.0])[4] and env.state().motor_velocity for _ in range(3)]
        env.close()
        return speeds
    every_substep = first_steps()
    once_late = first_steps(firmware_loop=True, action_delay_s=0.009)      # 3 of 4 substeps late
    once_now = first_steps(firmware_loop=True, action_delay_s=0.0)
    # From rest, 21 rad/s asked: 15 V from the first substep, or only for the last 3 ms of 12 ms.
    assert once_now[0] == pytest.approx(every_substep[0], rel=0.05)
    assert 0.1 * once_now[0] < once_late[0] < 0.5 * once_now[0]
    with pytest.raises(ValueError, match="action_delay_s"):
        robot.RockParams(action_delay_s=0.0121)            # more than a period


@pytest.mark.parametrize("make, message", [
    (lambda: robot.ProjectionController(kp_rad_s_per_rad=float("nan")),
     r"ProjectionController\.kp"),
    (lambda: robot.ProjectionController(dt_s=0.0), r"ProjectionController\.dt"),
    (lambda: robot.TaskConfig(command_period_s=(5.0, 3.0)), "command_period_s"),
    (lambda: robot.TaskConfig(terrain_height_m=(0.03, -0.01)), "terrain_height_m"),
    (lambda: compare.evaluate_tracking(robot.ProjectionController(), episodes=0), "episodes=0")])
def test_more_bad_settings_name_themselves(make, message):
    with pytest.raises(ValueError, match=message):
        make()


@pytest.mark.parametrize("mode", ["direction", "tape"])
def test_the_reward_is_scored_against_the_command_the_action_saw(mode):
    env = rock.RockEnv(terrain="flat", coast_steps=0, command_mode=mode,
                       command_period_s=(0.012, 0.012))        # a new command after every step
    try:
        obs, _ = env.reset(seed=2)
        for _ in range(40):
            seen = env.command.copy()
            obs, reward, _, _, info = env.step([1.0])
            velocity = info["velocity"][:2]
            assert not np.array_equal(env.command, seen)          # the next command differs
            np.testing.assert_array_equal(info["command"], seen)
            expected = robot.REWARD_WEIGHTS["direction"] * min(velocity @ seen, 0.5) * 0.012
            assert info["reward_terms"]["direction"] == pytest.approx(expected, abs=1e-12)
        assert abs(velocity @ seen) > 0.01                        # rolling by then
    finally:
        env.close()


def test_coasting_steps_say_so_in_info():
    env = rock.RockEnv(terrain="flat", coast_steps=3, coast_period=5, coast_random_phase=False)
    try:
        env.reset(seed=0)
        flags = [env.step([1.0])[4]["coasting"] for _ in range(10)]
        assert flags == [True, True, True, False, False] * 2
        assert env.last_action == 1.0                                   # a step that acted
    finally:
        env.close()


def test_each_episode_starts_at_a_random_point_of_the_coasting_period():
    env = rock.RockEnv(terrain="flat", coast_steps=3, coast_period=5)
    pattern = [True, True, True, False, False]
    try:
        starts = set()
        for seed in range(8):
            env.reset(seed=seed)
            flags = [env.step([1.0])[4]["coasting"] for _ in range(10)]
            start = env.coast_phase
            assert 0 <= start < 5
            assert flags == (pattern[start:] + pattern[:start]) * 2     # the same 3-in-5 rhythm
            starts.add(start)
        assert len(starts) >= 3                                         # not all in step
    finally:
        env.close()


def test_the_stick_sets_direction_and_gait_and_a_centred_stick_holds_action_0():
    assert robot.stick_command((0.05, 0.0)) is None                            # the dead zone
    assert np.allclose(robot.stick_command((0.0, 0.2)), (0.0, robot.STICK_PRECISE))  # precise gait
    assert np.allclose(robot.stick_command((0.45, -0.6)), (0.45, -0.6))        # length 0.75 kept
    assert np.allclose(robot.gait([[0.0, 0.5], [0.6, 0.45], [1.0, 0.0]]), [0.0, 0.5, 1.0])
    env = rock.RockEnv(terrain="flat", coast_steps=0)
    try:
        obs, info = env.reset(seed=0, options={"command": robot.stick((0.0, 1.0), 0.75)})
        assert np.allclose(obs[[robot.OBS_INDEX["command_x"], robot.OBS_INDEX["command_y"]]],
                           (0.0, 0.75))                                         # the policy sees it
        assert np.allclose(info["command"], (0.0, 1.0)) and info["deflection"] == 0.75
        _, _, _, _, info = env.step([1.0])
        assert not info["coasting"] and env.last_action == 1.0
        env.set_command((0.0, 0.0))                                             # centred: coast
        obs, _, _, _, info = env.step([1.0])
        assert info["coasting"] and env.last_action == 0.0
        assert np.allclose(info["command"], (0.0, 1.0))                         # direction kept
        assert np.allclose(obs[[robot.OBS_INDEX["command_x"], robot.OBS_INDEX["command_y"]]],
                           (0.0, 0.75))                              # and the policy's command
        env.set_command(robot.stick((1.0, 0.0), 0.3))                            # precise gait
        assert np.allclose(env.command, (robot.STICK_PRECISE, 0.0)) and not env.centred
        _, info = env.reset(seed=1, options={"command": (0.0, 0.0)})            # centred at reset
        assert env.centred and env.step([1.0])[4]["coasting"]
    finally:
        env.close()
    with pytest.raises(ValueError, match=r"TaskConfig.stick_range = \(0.3, 1\) must be"):
        robot.TaskConfig(stick_range=(0.3, 1))


def test_training_draws_the_deflection_with_each_new_command():
    env = rock.RockEnv(terrain="flat", stick_range=(robot.STICK_PRECISE, robot.STICK_FULL),
                       command_period_s=(0.012, 0.012))
    try:
        env.reset(seed=0)
        seen = {env.step([0.0])[4]["deflection"] for _ in range(20)}
        assert len(seen) >= 15 and all(0.5 <= s <= 1.0 for s in seen)      # a new one each step
    finally:
        env.close()


def stalled_obs(rolling_rad_s=0.0, error_rad=0.02):
    """An observation (45,) of a shell at rest rolling_rad_s about w, error_rad off its angle."""
    col, obs = robot.OBS_INDEX, np.zeros(robot.OBS_SIZE)
    obs[col["command_x"]], obs[col["cos_motor_angle"]] = 0.5, 1.0
    obs[col["gyro_w_rad_s"]] = rolling_rad_s * robot.OBS_SCALES[col["gyro_w_rad_s"]]
    obs[col["sin_projection_angle"]], obs[col["cos_projection_angle"]] = (math.sin(error_rad),
                                                                          math.cos(error_rad))
    return obs


def test_stall_recovery_holds_kicks_hands_back_and_gives_up():
    recovery = robot.StallRecovery(lambda obs: np.array([0.01], dtype=np.float32))
    hold, kick = recovery.steps["hold_s"], recovery.steps["kick_s"]
    actions = [float(recovery(stalled_obs())[0]) for _ in range(hold + kick + 1)]
    assert actions[:hold - 1] == [pytest.approx(0.01)] * (hold - 1)          # holding
    assert actions[hold - 1:hold - 1 + kick] == [recovery.kick] * kick          # the kick
    assert actions[hold - 1 + kick] == pytest.approx(0.01) and recovery.fired == 1  # handed back
    for _ in range(10 * (hold + kick)):                            # a wall: nothing moves
        recovery(stalled_obs())
    assert recovery.gave_up and recovery.fired == recovery.retries
    recovery(stalled_obs(), stick=(0.0, 0.0))                      # centring the stick re-arms it
    assert not recovery.gave_up
    again = [float(recovery(stalled_obs())[0]) for _ in range(hold)]
    assert again[-1] == recovery.kick and recovery.fired == recovery.retries + 1
    rolling = [recovery(stalled_obs(rolling_rad_s=2.0))[0] for _ in range(3 * hold)]
    turning = [recovery(stalled_obs(error_rad=1.0))[0] for _ in range(3 * hold)]
    assert set(np.round(rolling[kick:] + turning, 6)) == {np.float32(0.01).round(6)}


def test_stall_recovery_counts_kicks_until_it_rolls_free_for_clear_s():
    recovery = robot.StallRecovery(lambda obs: np.array([0.0], dtype=np.float32))
    hold, kick, clear = (recovery.steps[k] for k in ("hold_s", "kick_s", "clear_s"))
    for gap, expected in ((clear - 1, 2), (clear, 1)):    # free steps between two stalls
        recovery.reset()
        for _ in range(hold + kick - 1):
            recovery(stalled_obs())
        for _ in range(gap):
            recovery(stalled_obs(rolling_rad_s=2.0))
        for _ in range(hold):
            recovery(stalled_obs())
        assert (recovery.fired, recovery.attempts) == (2, expected), gap


def test_stall_recovery_never_fires_on_a_centred_stick_and_checks_its_inputs():
    recovery = robot.StallRecovery(robot.ProjectionController())        # the controller alone
    for _ in range(5 * recovery.steps["hold_s"]):
        recovery(stalled_obs(), stick=robot.stick((1, 0), 0.05))        # inside the dead zone
    assert recovery.fired == 0
    bad = stalled_obs()
    bad[7] = np.nan
    with pytest.raises(ValueError, match="finite"):
        recovery(bad)
    with pytest.raises(ValueError, match="finite 2-vector"):
        recovery(stalled_obs(), stick=(np.nan, 0.0))
    assert robot.StallRecovery(recovery, retries=np.int64(3)).retries == 3


@pytest.mark.parametrize("name, value", [("hold_s", 0.0), ("rest_rad_s", 0.0), ("error_rad", 0.0),
                                         ("kick", 0.0), ("kick", 1.5), ("retries", 2.5),
                                         ("kick_s", float("nan")), ("dt_s", 0.0)])
def test_stall_recovery_names_a_bad_setting(name, value):
    with pytest.raises(ValueError, match=rf"StallRecovery\.{name} = {value!r}"):
        robot.StallRecovery(None, **{name: value})
