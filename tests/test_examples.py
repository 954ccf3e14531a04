import glob
import math
import os
import sys

import numpy as np
import pytest
import pybullet as p

import robot
import rock



def test_jump_leaves_the_ground_long_and_high_enough(tmp_path):
    from examples import jump
    result = jump.run(plot=True, out_dir=str(tmp_path))
    assert result["series"]["t_s"].shape == result["series"]["clearance_m"].shape
    assert result["left_ground"]
    assert result["airborne_ms"] >= 100.0                      # >= 100 ms with no contact at all
    assert result["apex_clearance_m"] >= 0.015                 # and >= 1.5 cm under the shell
    assert result["max_pendulum_speed_rad_s"] > result["lift_off_speed_estimate_rad_s"]
    assert os.path.exists(result["plot"])


def test_no_jump_without_enough_voltage():
    from examples import jump
    # 1 V cannot spin past the lift-off speed
    assert not jump.run(plot=False, volts=1.0)["left_ground"]


def test_smoke_snapshots(tmp_path):
    from examples import snapshots
    result = snapshots.run(out_dir=str(tmp_path), seconds=0.6)
    assert result["turn_frames"] >= 2 and result["turn_robot_pixels"] > 100
    assert os.path.exists(result["jump_plot"])


def test_smoke_shell_sweep(tmp_path, monkeypatch):
    from examples import shell_sweep
    monkeypatch.setattr(shell_sweep, "SHELLS", shell_sweep.SHELLS[:1] + shell_sweep.SHELLS[4:5])
    rows = shell_sweep.run(plot=True, seeds=[0], episodes=1, out_dir=str(tmp_path))
    assert [r["shell"] for r in rows[:2]] == ["sphere", "15%"] and os.path.exists(rows[-1]["plot"])


def test_teleop_keys_to_the_stick():
    from examples import teleop
    down, hit = p.KEY_IS_DOWN, p.KEY_WAS_TRIGGERED
    direction, deflection = teleop.stick_from_keys({ord("f"): hit}, (1, 0), robot.STICK_PRECISE)
    assert deflection == robot.STICK_FULL and np.allclose(direction, (1, 0))   # f: full stick
    _, deflection = teleop.stick_from_keys({ord("f"): hit}, (1, 0), robot.STICK_FULL)
    assert deflection == robot.STICK_PRECISE                                   # f again: precise
    _, deflection = teleop.stick_from_keys({ord("c"): hit}, (1, 0), robot.STICK_FULL)
    assert deflection == 0.0                                                  # c: centred, coast
    direction, deflection = teleop.stick_from_keys({p.B3G_UP_ARROW: down}, (1, 0), 0.0)
    assert deflection == robot.STICK_PRECISE and np.allclose(direction, (0, 1))  # an arrow: back


def test_teleop_keys_to_direction():
    from examples import teleop
    down = p.KEY_IS_DOWN
    assert np.allclose(teleop.direction_from_keys({p.B3G_UP_ARROW: down}, (1, 0)), (0, 1))
    both = teleop.direction_from_keys({p.B3G_UP_ARROW: down, p.B3G_RIGHT_ARROW: down}, (1, 0))
    assert np.allclose(both, (math.sqrt(0.5), math.sqrt(0.5)))
    assert np.allclose(teleop.direction_from_keys({}, (0.6, 0.8)), (0.6, 0.8))  # nothing held: keep
    opposite = {p.B3G_LEFT_ARROW: down, p.B3G_RIGHT_ARROW: down}
    assert np.allclose(teleop.direction_from_keys(opposite, (0, -1)), (0, -1))


@pytest.mark.slow
def test_smoke_compare():
    from examples import compare
    import rock

    results = compare.run(
        {"projection": robot.ProjectionController}, episodes=1, seeds=[0], first_seed=200_002
    )
    assert results["projection"]["rectangle"]["tape"]["completed"] in ("0/1", "1/1")
    assert results["projection"]["rectangle"]["corners"]["completed"] in ("0/1", "1/1")
    # first_seed reaches it
    alone = compare.evaluate_tracking(robot.ProjectionController(), episodes=1, seed=200_002)
    assert (
        results["projection"]["per_episode_velocity_along_m_s"]
        == alone["per_episode_velocity_along_m_s"]
    )
    other = compare.evaluate_tracking(robot.ProjectionController(), episodes=1, seed=50_001)
    assert other["per_episode_velocity_along_m_s"] != alone["per_episode_velocity_along_m_s"]


@pytest.mark.slow
def test_smoke_gaits(tmp_path):
    import agent
    from examples import gaits
    result = gaits.run(agent.SHIPPED_POLICY, sticks=(0.5, 1.0), episodes=1, laps=1, jobs=2,
                       out_dir=str(tmp_path))
    names = [(p["name"], p["stick"]) for p in result["points"]]
    assert names == [("policy", 0.5), ("policy", 1.0), ("projection", 1.0)]
    assert os.path.exists(result["plot"]) and result["table"].count("\n| ") == 3
    with pytest.raises(ValueError, match=r"stick=0.3 must be in \[0.5, 1.0\]"):
        gaits.run(agent.SHIPPED_POLICY, sticks=(0.3,))


def test_a_fixed_stick_meets_the_same_episodes_as_full_stick():
    from examples import compare
    # no deflection drawn: the same commands (directions) at any fixed stick as with no deflection
    # ever drawn, so stick settings pair episode by episode; the controller steers by direction
    never, half = (rock.RockEnv(terrain="flat", stick_range=(s, s)) for s in (1.0, 0.5))
    never._draw_deflection = lambda rng: None                   # a stream with no draw for it
    try:
        for env in (never, half):
            env.reset(seed=7)
        changes = 0
        for _ in range(600):
            a, b = never.step([0.0])[4], half.step([0.0])[4]
            assert np.array_equal(a["command"], b["command"]) and b["deflection"] == 0.5
            changes += not np.array_equal(a["command"], never.direction)
        assert changes >= 1                                     # 7.2 s: the command did change
    finally:
        never.close(), half.close()
    assert compare.evaluate_tracking(robot.ProjectionController(), episodes=1, stick=0.5,
                                     terrain="flat")["samples"] > 0


def test_every_default_evaluation_seed_is_the_held_out_one():
    import inspect
    from examples import compare, seed_study
    assert compare.HELD_OUT_SEED == 200_001
    for function, name in ((compare.evaluate_tracking, "seed"), (compare.evaluate, "first_seed"),
                           (compare.run, "first_seed"), (seed_study.run, "first_seed")):
        assert inspect.signature(function).parameters[name].default == 200_001, function


def test_paired_difference_by_hand():
    from examples import compare
    results = {"projection": {"per_episode_velocity_along_m_s": [0.1, 0.2, 0.3],
                              "per_episode_heading_error_deg": [60.0, float("nan"), 50.0]},
               "policy": {"per_episode_velocity_along_m_s": [0.2, 0.2, 0.5],
                          "per_episode_heading_error_deg": [50.0, 40.0, 40.0]}}
    d = compare.paired_difference(results, "policy")
    # differences 0.1, 0.0, 0.2: mean 0.1, population std sqrt(2/300) = 0.08165, / sqrt(2) = 0.05774
    assert d["velocity_along_m_s"] == pytest.approx((0.1, 0.057735), abs=1e-6)
    # the episode without a moving sample drops out: -10, -10 -> mean -10, spread 0
    assert d["heading_error_deg"] == pytest.approx((-10.0, 0.0))


def test_smoke_teleop_headless():
    from examples import teleop
    result = teleop.run(max_steps=30, render_mode=None)
    assert result["steps"] == 30 and result["path"].shape == (31, 2)


def test_print_shell_writes_two_closed_halves(tmp_path):
    from examples import print_shell
    result = print_shell.run(out_dir=str(tmp_path))
    for name in print_shell.HALVES:
        assert result[name]["closed"]
        triangles = print_shell.read_stl(result[name]["path"])
        assert len(triangles) == result[name]["triangles"]


def test_examples_write_only_under_runs(tmp_path, monkeypatch):
    from examples import projection_demo
    monkeypatch.chdir(tmp_path)
    out = projection_demo.run(seconds=0.2, directions=1)
    assert os.path.relpath(out["plot"], tmp_path).startswith("runs")
    assert len(out["paths"]) == 1 and out["figure"] is not None
    assert sorted(os.listdir(tmp_path)) == ["runs"]


def test_learning_curve_reads_a_training_log(tmp_path):
    from examples import learning_curve
    log = os.path.join(os.path.dirname(__file__), "..", "policies", "rock_policy_log.csv")
    out = learning_curve.run(log, baseline_m_s=0.16, out_dir=str(tmp_path))
    assert os.path.exists(out["plot"]) and len(out["log"]["steps"]) == 1270


def test_learning_curve_summary_reads_a_window_by_hand():
    from examples import learning_curve
    log = {"steps": [100, 200, 300, 400], "velocity_along_m_s": [0.0, 0.1, 0.3, 9.0],
           "kl": [1.0, 0.01, 0.03, 1.0], "clip_fraction": [0, 0.1, 0.2, 0],
           "explained_variance": [0, 0.5, 0.7, 0]}
    assert learning_curve.summary(log, 200, 300) == {
        "iterations": 2, "v.d m/s": 0.2, "kl": 0.02, "clip_fraction": 0.15,
        "explained_variance": 0.6}
    with pytest.raises(ValueError, match=r"\[500, 600\].*from 100 to 400"):
        learning_curve.summary(log, 500, 600)


EXAMPLES = os.path.join(os.path.dirname(__file__), "..", "examples")
SCRIPTS = sorted(os.path.basename(f)[:-3] for f in glob.glob(os.path.join(EXAMPLES, "*.py"))
                 if not f.endswith("__init__.py"))


@pytest.mark.parametrize("script", SCRIPTS)
def test_every_example_script_has_help(script, monkeypatch, capsys):
    # Run as __main__ in this process (its imports are loaded once for all scripts); the fresh
    # process a student starts is the next test's.
    import runpy
    path = os.path.join(EXAMPLES, f"{script}.py")
    monkeypatch.setattr(sys, "argv", [path, "--help"])
    with pytest.raises(SystemExit) as done:
        runpy.run_path(path, run_name="__main__")
    assert done.value.code == 0 and "usage" in capsys.readouterr().out


def test_an_example_script_runs_from_a_fresh_interpreter():
    import subprocess
    path = os.path.join(EXAMPLES, "rectangle.py")
    out = subprocess.run([sys.executable, path, "--help"], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0 and "--operator" in out.stdout, out.stderr[-500:]


def test_tape_points_and_progress_by_hand():
    from examples import rectangle
    assert rectangle.PERIMETER_M == 10.0
    assert np.allclose(rectangle.tape_point(0.0), [-1.5, -1.0])
    assert np.allclose(rectangle.tape_point(3.5), [1.5, -0.5])         # 0.5 m up the second edge
    assert np.allclose(rectangle.tape_point(10.4), [-1.1, -1.0])       # wraps round
    # a point 0.3 m inside the first edge's middle projects to its middle, not behind
    assert rectangle.tape_progress(np.array([0.0, -0.7]), 1.2) == pytest.approx(1.5, abs=0.01)
    assert rectangle.tape_progress(np.array([-1.5, -1.0]), 1.2) == 1.2  # never goes back


def test_rectangle_with_both_operators_completes_on_flat_ground():
    from examples import rectangle
    for operator in ("tape", "corners"):
        lap = rectangle.run("projection", seed=0, plot=False, operator=operator)
        assert lap["completed"] and lap["corners_reached"] == 4 and lap["operator"] == operator
    with pytest.raises(ValueError, match="operator"):
        rectangle.run(operator="people")


@pytest.mark.slow
def test_seed_study_trains_scores_and_tabulates(tmp_path):
    from examples import seed_study
    flags = ["--total-steps", "64", "--num-envs", "4", "--steps-per-env", "16"]
    study = seed_study.run(flags, seeds=[0], episodes=1, rectangle_seeds=[0], jobs=1,
                           out_dir=str(tmp_path), sticks=(0.5, 1.0))
    row = study["rows"][0]
    assert row["steps"] == 64 and set(row["policy_laps"]) == {"tape", "corners"}
    assert [r["stick"] for r in study["rows"]] == [0.5, 1.0]           # one row per stick
    assert study["table"].count("\n| 0 | 0.5 | 64 |") == 1
    assert study["table"].count("\n| 0 | 1.0 | 64 |") == 1
    assert open(tmp_path / "table.md").read().strip() == study["table"]


def test_a_robot_far_from_the_tape_makes_no_progress():
    from examples import rectangle
    assert rectangle.tape_progress(np.array([0.0, 5.0]), 1.0) == 1.0


def test_smoke_firmware_loop_drives_the_robot_off_the_corner():
    pytest.importorskip("deploy")                 # the sketch's inference: TFLite Micro
    from examples import firmware_loop
    lap = firmware_loop.run("projection", seed=2, time_limit_s=3.0)
    assert not lap["completed"] and lap["path_length_m"] > 0.3 and lap["reboots"] == 0
    assert "motor module timeout 0.100 s, read back" in lap["serial"]


def test_firmware_in_the_loop_completes_the_rectangle_in_policy_mode():
    # Seed 1, at the precise stick (firmware_loop's default): with stall recovery every seed of 0-9
    # laps, in the firmware and in Python (docs/RESULTS.md, "The firmware in the loop"); before it,
    # with the policy shipped until 820bef1, the firmware's got stuck on 6 and 7, Python's on 0.
    pytest.importorskip("deploy")                 # the sketch's inference: TFLite Micro
    from examples import firmware_loop
    lap = firmware_loop.run("policy", seed=1, time_limit_s=60.0)
    assert lap["completed"] and lap["corners_reached"] == 4
    assert lap["overruns"] == 0 and lap["reboots"] == 0 and lap["longest_loop_us"] < 12_000


def test_compare_leaves_the_int8_model_out_without_the_deploy_extra(monkeypatch, capsys):
    from examples import compare
    monkeypatch.setitem(sys.modules, "deploy", None)          # as if the extra were not installed
    assert sorted(compare.shipped_controllers()) == ["policy", "projection"]
    assert "int8 left out" in capsys.readouterr().out
    assert sorted(compare.shipped_controllers("runs/ppo/checkpoint.pt")) == ["policy", "projection"]


def test_stalled_is_the_recoverys_state_and_ratios_pair_the_laps_both_complete():
    from examples import stall
    at_rest = np.zeros(robot.OBS_SIZE, np.float32)
    at_rest[robot.OBS_INDEX["command_x"]] = 0.5
    at_rest[robot.OBS_INDEX["cos_projection_angle"]] = 1.0        # theta = 0 = q: error 0
    at_rest[robot.OBS_INDEX["cos_motor_angle"]] = 1.0
    rolling = at_rest.copy()
    gyro = robot.OBS_INDEX["gyro_w_rad_s"]
    rolling[gyro] = 3.0 * robot.OBS_SCALES[gyro]                   # 3 rad/s
    asking = at_rest.copy()
    asking[robot.OBS_INDEX["sin_projection_angle"]] = 1.0          # theta = pi / 2: asks for 1
    asking[robot.OBS_INDEX["cos_projection_angle"]] = 0.0
    assert [stall.stalled(o) for o in (at_rest, rolling, asking)] == [True, False, False]
    laps = {"a": {0: (True, 22.0, 0.3, 0), 1: (True, 30.0, 0.9, 2), 2: (False, 300.0, 2.0, 5)},
            "b": {0: (True, 20.0, 0.2, 0), 1: (False, 300.0, 1.0, 0), 2: (True, 25.0, 0.4, 0)}}
    assert stall.ratios(laps, "a", "b") == (1.1, 1.5, 1)                  # seed 0 alone


def test_the_teacher_controller_is_the_recipes_teacher_and_its_ramp_is_checked():
    from examples import stall
    import recipe
    obs = np.zeros(robot.OBS_SIZE, np.float32)
    obs[robot.OBS_INDEX["command_x"]] = 0.5
    obs[robot.OBS_INDEX["cos_motor_angle"]] = 1.0
    near_pi = np.pi - 0.05                                         # error 0.05 rad short of pi
    obs[robot.OBS_INDEX["sin_projection_angle"]] = np.sin(near_pi)
    obs[robot.OBS_INDEX["cos_projection_angle"]] = np.cos(near_pi)
    assert stall.make_controller("projection")(obs)[0] == 1.0       # the law's jump: full action
    teacher = stall.make_controller("teacher:0.25")
    assert teacher(obs)[0] == recipe.teacher_actions(obs[None], 0.25)[0, 0]
    assert abs(teacher(obs)[0] - 0.05 / 0.25) < 1e-5               # on the ramp, not the jump
    for bad in ("teacher:wide", "teacher:-0.1"):
        with pytest.raises(ValueError, match="teacher|ramp"):
            stall.make_controller(bad)


def test_smoke_digests_replay_within_one_process():
    from examples import digests
    first = digests.trajectory("rough", "tape", (0.5, 1.0), steps=40)
    assert len(first) == 16 and int(first, 16) >= 0
    assert digests.trajectory("rough", "tape", (0.5, 1.0), steps=40) == first   # same seed
    assert digests.trajectory("rough", "tape", (0.5, 1.0), steps=40, seed=4) != first


@pytest.mark.slow  # a whole lap, filmed
def test_smoke_animation_films_a_lap_a_turn_and_a_jump(tmp_path):
    from PIL import Image
    from examples import animation
    result = animation.run(every=200, out_dir=str(tmp_path))
    assert result["lap_frames"] >= 5          # one lap of a chaotic robot: not its figures
    for name, path in result["paths"].items():
        assert Image.open(path).n_frames >= 5 and result["bytes"][name] < 2e6, name


@pytest.mark.slow
def test_ablation_pairs_each_policy_against_the_first(capsys):
    import agent
    from examples import ablation
    results = ablation.run([agent.SHIPPED_POLICY, agent.SHIPPED_POLICY], episodes=2,
                           conditions=(False,), first_seed=200_002)
    shipped = results[(agent.SHIPPED_POLICY, False)]["per_episode_velocity_along_m_s"]
    alone = ablation.score(agent.SHIPPED_POLICY, 2, False, 200_002)[1]
    assert shipped == alone["per_episode_velocity_along_m_s"] and len(shipped) == 2
    assert results[("projection", False)]["per_episode_velocity_along_m_s"] != shipped
    assert "+0.000 +- 0.000" in capsys.readouterr().out              # a policy minus itself
