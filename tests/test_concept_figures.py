import math
import os

import numpy as np
import pytest

import robot


def test_the_concept_pages_numbers_hold():
    # The numbers alone (no figure, no rollout): the fast set's check of the pages' worked examples.
    pytest.importorskip("deploy")                 # deploy.quantize needs the deploy extra
    from examples import concept_figures
    check_numbers({"projection": concept_figures.projection_example(),
                   "sweep": concept_figures.singularity_sweep(),
                   "gae": concept_figures.gae_example(),
                   "int8_input": concept_figures.input_grid()})


@pytest.mark.slow
def test_concept_figures_are_written_and_their_numbers_hold(tmp_path):
    pytest.importorskip("deploy")                 # the int8 figures need the deploy extra
    from examples import concept_figures
    result = concept_figures.run(out_dir=str(tmp_path), calibration_episodes=1)
    for name, path in result["paths"].items():
        assert os.path.dirname(path) == str(tmp_path) and os.path.getsize(path) > 10_000, name
    check_numbers(result)
    # Equalisation leaves the float function as it was.
    assert result["equalisation"]["function_change"] < 1e-9


def check_numbers(result):
    """The worked examples the concept pages quote, each against a hand computation."""
    from examples import concept_figures
    # The worked pose of docs/concepts/projection_controller.md: lying on its side, the motor
    # axis raised 30 deg about x, so u = (1, 0, 0), v = (0, 0.5, -0.866), w = (0, 0.866, 0.5);
    # d = (0.7071, 0.7071). Eq. (2): atan2(u_x d_y - u_y d_x, v_y d_x - v_x d_y)
    # = atan2(0.7071, 0.5 x 0.7071) = atan2(1, 0.5) = 63.43 deg, w_z = 0.5 > 0: no + pi.
    e = result["projection"]
    assert np.allclose(e["u"], [1, 0, 0], atol=1e-12)
    assert np.allclose(e["w"], [0, math.cos(math.pi / 6), 0.5], atol=1e-12)
    assert e["theta_eq2"] == pytest.approx(math.atan2(1, 0.5), abs=1e-12)
    assert e["theta"] == pytest.approx(robot.projection_angle(e["quat_xyzw"], e["command"]))
    assert e["theta"] == pytest.approx(e["theta_eq2"], abs=1e-12)
    # Eq. (1): the pendulum's ground projection is lambda d with lambda > 0. p = 44 mm x
    # (cos t u + sin t v), cos t = 1/sqrt(1.25), sin t = 0.5/sqrt(1.25): ground part 44 x
    # 0.4472 (1, 1) mm, so lambda = 44 x 0.4472 x sqrt(2) = 27.83 mm
    # (= 44 w_z / sqrt(1 - (w . (z x d))^2) = 44 x 0.5 / sqrt(1 - 0.375)).
    assert abs(e["cross"]) < 1e-12
    assert e["lambda_m"] == pytest.approx(0.044 * 0.5 / math.sqrt(0.625), abs=1e-9)
    assert e["lambda_closed_m"] == pytest.approx(e["lambda_m"], abs=1e-12)

    # The sweep's angles are robot.projection_angle's, and away from w_z = 0 every pose puts the
    # pendulum's shadow on the command's side (lambda > 0).
    sweep = result["sweep"]
    lean, offset = sweep["lean_deg"][40], sweep["offsets_deg"][2]
    quat = robot.quat_from_matrix(concept_figures.side_pose(lean))
    d = (math.cos(math.radians(offset)), math.sin(math.radians(offset)))
    assert sweep["theta"][2, 40] == pytest.approx(
        math.remainder(robot.projection_angle(quat, d), 2 * math.pi), abs=1e-12)
    away = np.abs(sweep["lean_deg"]) > 1.0
    assert np.all(sweep["reach"][:, away] > 0)

    # GAE worked example (gamma 0.9, lambda 0.5): t=4 terminal: 1 - 1 = 0; t=3: 1 + 0.9 - 2 = -0.1;
    # t=2: 1 + 1.8 - 3 + 0.45 (-0.1) = -0.245; t=1 cut off: 1 + 0.9 x 6 - 5 = 1.4, no carry;
    # t=0: 1 + 4.5 - 4 + 0.45 x 1.4 = 2.13
    assert np.allclose(result["gae"]["advantages"], [2.13, 1.4, -0.245, -0.1, 0.0])

    # The int8 input grid of docs/DESIGN.md: scale 1/127.5, zero point -1, -0.996 .. 1.004.
    grid = result["int8_input"]
    assert grid["lowest"] == pytest.approx(-127 / 127.5) and grid["highest"] == pytest.approx(
        128 / 127.5)
    assert grid["max_error_inside"] <= 0.5 / 127.5 + 1e-6
