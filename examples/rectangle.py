"""The paper's experiment in simulation: an operator steers ROCK around a 2 m x 3 m rectangle.

    python examples/rectangle.py                          # projection controller, flat ground
    python examples/rectangle.py policy --terrain rough   # the shipped policy, rough, full stick
    python examples/rectangle.py --operator corners       # the operator who aims at the corners

Two operators, each a model of the person with the joystick:
  * "tape" (default): follows the tape as a person does, commanding the direction to a spot
    lookahead_m further along the tape than the point of the tape nearest the robot;
  * "corners": commands the direction from the robot to the next corner, and moves on to the
    corner after it once the robot is within 0.2 m.
The lap is complete when the robot is back at the start corner, having gone round. The stick's
deflection (--stick) is the operator's: by default the precise gait on flat ground, where the tape
is, and full stick on rough ground.
"""
if __name__ == "__main__":  # a run starts here: pin the CPU kernels before numpy and torch load
    import cpu; cpu.pin()  # noqa: E702
import numpy as np

import examples
import robot
import rock

# 3 m x 2 m, centred on the terrain, driven counter-clockwise from the first corner
CORNERS = np.array([[-1.5, -1.0], [1.5, -1.0], [1.5, 1.0], [-1.5, 1.0]])
SWITCH_RADIUS_M = 0.2
LOOKAHEAD_M = 0.4
"""How far ahead along the tape the tape-following operator aims: a person walking beside."""
# path points this close to a corner count as turning, the rest as the straights
CORNER_ZONE_M = 0.5
EDGES = np.roll(CORNERS, -1, axis=0) - CORNERS                                      # (4, 2)
EDGE_LENGTHS_M = np.linalg.norm(EDGES, axis=1)                                   # (4,)
EDGE_START_M = np.concatenate([[0.0], np.cumsum(EDGE_LENGTHS_M)])                  # (5,)
PERIMETER_M = EDGE_START_M[-1]


def cross_track_m(points, corners=CORNERS) -> np.ndarray:
    """Distance of each point (N, 2) to the rectangle's perimeter."""
    distances = []
    for a, b in zip(corners, np.roll(corners, -1, axis=0)):
        t = np.clip(((points - a) @ (b - a)) / ((b - a) @ (b - a)), 0.0, 1.0)
        distances.append(np.linalg.norm(points - (a + t[:, None] * (b - a)), axis=1))
    return np.min(distances, axis=0)


def on_straights(points, corners=CORNERS, zone_m=CORNER_ZONE_M) -> np.ndarray:
    """True for each point (N, 2) farther than zone_m from every corner: where the robot should
    run along an edge."""
    return np.min(np.linalg.norm(points[:, None, :] - corners[None], axis=2), axis=1) > zone_m


def tape_point(s_m) -> np.ndarray:
    """The point(s) of the tape at arc length s_m (a number or an array) from the first corner,
    wrapping round: (2,) or (..., 2)."""
    s = np.asarray(s_m, dtype=float) % PERIMETER_M
    k = np.minimum(np.searchsorted(EDGE_START_M, s, side="right") - 1, 3)
    return CORNERS[k] + EDGES[k] * (s - EDGE_START_M[k])[..., None] / EDGE_LENGTHS_M[k][..., None]


def tape_progress(point, previous_m, window_m=0.3, step_m=0.01, reach_m=0.6) -> float:
    """Arc length (unwrapped, never decreasing) of the tape point nearest `point`, searched within
    window_m of the previous progress so that the operator never jumps across the rectangle; a
    robot farther than reach_m from the tape makes no progress (it must come back first)."""
    candidates = previous_m + np.arange(-window_m, window_m + step_m / 2, step_m)
    distances = np.linalg.norm(tape_point(candidates) - point, axis=1)            # (61,)
    k = int(np.argmin(distances))
    return max(previous_m, float(candidates[k])) if distances[k] <= reach_m else previous_m


def lap_figures(path, completed, time_s, corners_reached, names) -> dict:
    """The lap's figures from its path (N, 2) sampled every control step: names first, then
    completed, time, speed, path length, corners, cross-track errors; and the path itself."""
    errors = cross_track_m(path)
    straight = errors[on_straights(path)]
    return {**names, "completed": completed, "time_s": round(time_s, 2),
            "mean_speed_m_s": round(float(PERIMETER_M / time_s), 4) if completed else 0.0,
            "path_length_m": round(float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum()), 3),
            "corners_reached": 4 if completed else min(corners_reached, 3),
            "cross_track_rms_m": round(float(np.sqrt(np.mean(errors ** 2))), 4),
            "cross_track_max_m": round(float(errors.max()), 4),
            # nan if the path never left the corners
            "cross_track_rms_straights_m": round(float(np.sqrt(np.mean(straight ** 2))), 4)
            if len(straight) else float("nan"),
            "path": path, "cross_track_m": errors}


def make_controller(controller):
    if callable(controller):
        return controller
    if controller == "projection":
        return robot.ProjectionController()
    if controller == "policy":
        import agent
        return agent.load_policy(agent.SHIPPED_POLICY)
    if controller == "int8":
        import deploy
        return deploy.Int8Policy(deploy.SHIPPED_MODEL)
    raise ValueError(f"controller={controller!r} must be 'projection', 'policy', 'int8' or a "
                     "callable obs -> action")


def operator_stick(terrain) -> float:
    """The deflection an operator who sees the ground chooses: the precise gait on the flat ground
    the tape lies on, the fast one on rough ground (docs/concepts/the_stick.md)."""
    return robot.STICK_PRECISE if terrain == "flat" else robot.STICK_FULL


def run(controller="projection", terrain="flat", seed=0, plot=True, time_limit_s=300.0,
        out_dir=None, randomize=False, operator="tape", lookahead_m=LOOKAHEAD_M,
        stick=None, on_step=None, render_mode=None, recovery=True,
        params=None) -> dict:
    """One lap (params: the robot's, robot.RockParams), the operator's stick at deflection stick
    (robot.STICK_PRECISE: the precise gait; None: the operator's choice for the ground,
    operator_stick), the controller wrapped in
    robot.StallRecovery unless recovery is False (its kicks: "stall_kicks"); on_step(env), if
    given, after every step (examples/animation.py films the lap with it, render_mode "rgb_array").
    Returns
    its figures, the path (N, 2), the cross-track error along it and (plot) the figure and its
    file."""
    if operator not in ("tape", "corners"):
        raise ValueError(f"operator={operator!r} must be 'tape' or 'corners'")
    stick = operator_stick(terrain) if stick is None else stick
    examples.check_stick(stick)
    name = controller if isinstance(controller, str) else type(controller).__name__
    controller = make_controller(controller)
    if recovery:
        controller = robot.StallRecovery(controller)
    env = rock.RockEnv(render_mode, params, terrain=terrain, randomize=randomize, coast_steps=0,
                       command_period_s=None, max_lean_deg=0.0, episode_s=time_limit_s)
    try:
        obs, info = env.reset(seed=seed, options={"position": CORNERS[0], "yaw": 0.0,
                                                  "command": (stick, 0.0)})
        if hasattr(controller, "reset"):
            controller.reset()
        target, progress, path, completed = 1, 0.0, [info["position"][:2]], False
        truncated = False
        while not truncated:
            position = info["position"][:2]
            if operator == "tape":
                progress = tape_progress(position, progress)
                completed = bool(progress >= PERIMETER_M - SWITCH_RADIUS_M)
                aim = tape_point(progress + lookahead_m)
            else:
                if np.linalg.norm(CORNERS[target % 4] - position) < SWITCH_RADIUS_M:
                    completed, target = target == 4, target + 1
                aim = CORNERS[target % 4]
            if completed:
                break
            vector = robot.stick(aim - position, stick)
            env.set_command(vector)
            obs, _, terminated, truncated, info = env.step(
                controller(obs, vector) if recovery else controller(obs))
            path.append(info["position"][:2])
            if on_step is not None:
                on_step(env)
            if terminated:
                break
        time_s = len(path[1:]) * env.params.control_period_s
    finally:
        env.close()
    path = np.array(path)
    passed = int(np.searchsorted(EDGE_START_M[1:], progress, side="right"))   # corners passed
    reached = passed if operator == "tape" else target - 1
    result = lap_figures(path, completed, time_s, reached,
                         {"controller": name, "terrain": terrain, "operator": operator,
                          "stick": stick, "recovery": recovery})
    result["stall_kicks"] = controller.fired if recovery else 0
    print({k: v for k, v in result.items() if k not in ("path", "cross_track_m")})
    if plot:
        import matplotlib.pyplot as plt
        fig, ax = plt.subplots(figsize=(6, 4.5))
        closed = np.vstack([CORNERS, CORNERS[:1]])
        ax.plot(closed[:, 0], closed[:, 1], color="tab:blue", lw=6, alpha=0.4,
                label="target (tape)")
        ax.plot(path[:, 0], path[:, 1], color="goldenrod", lw=1.5, label="robot path")
        ax.plot(*path[0], "ko", label="start")
        ax.set_aspect("equal")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        status = (f"{result['time_s']:.1f} s, {result['mean_speed_m_s']:.2f} m/s" if completed
                  else f"not completed, {result['corners_reached']} of 4 corners")
        ax.set_title(f"{name}, {terrain}, {operator} operator, stick {stick:g}: {status}\n"
                     f"cross-track RMS {result['cross_track_rms_m']:.2f} m, max "
                     f"{result['cross_track_max_m']:.2f} m")
        ax.legend(loc="center", fontsize=8)                  # inside the tape, off the path
        result["figure"] = fig
        result["plot"] = examples.save(fig, out_dir, "rectangle",
                                       f"rectangle_{name}_{terrain}.png")
    return result


if __name__ == "__main__":
    parser = examples.cli(__doc__)
    parser.add_argument("controller", nargs="?", default="projection",
                        choices=["projection", "policy", "int8"])
    parser.add_argument("--terrain", default="flat", choices=["flat", "rough"])
    parser.add_argument("--operator", default="tape", choices=["tape", "corners"])
    parser.add_argument("--lookahead", type=float, default=LOOKAHEAD_M,
                        help=f"the tape operator's lookahead, m (default {LOOKAHEAD_M})")
    parser.add_argument("--stick", type=examples.stick_arg, default=None,
                        help=f"the stick's deflection: {robot.STICK_PRECISE} the precise gait, "
                        f"{robot.STICK_FULL} the fast one (default: precise on flat ground, full "
                        "on rough)")
    examples.recovery_flag(parser)
    args = parser.parse_args()
    examples.script_backend()
    run(args.controller, args.terrain, seed=args.seed, operator=args.operator,
        lookahead_m=args.lookahead, stick=args.stick, recovery=args.recovery,
        out_dir=examples.DOCS if args.docs else args.out_dir)
