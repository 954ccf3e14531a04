"""The paper's experiment in simulation: an operator steers ROCK around a 2 m x 3 m rectangle.

    python examples/rectangle.py                          # projection controller, flat ground
    python examples/rectangle.py policy --terrain rough   # the shipped policy, rough terrain

The operator model does what the person with the joystick did: it commands the direction from the
robot toward the next corner, and moves on to the corner after it once the robot is within 0.2 m.
"""
import numpy as np

import examples
import rock

# 3 m x 2 m, centred on the terrain
CORNERS = np.array([[-1.5, -1.0], [1.5, -1.0], [1.5, 1.0], [-1.5, 1.0]])
SWITCH_RADIUS_M = 0.2
# path points this close to a corner count as turning, the rest as the straights
CORNER_ZONE_M = 0.5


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


def make_controller(controller):
    if callable(controller):
        return controller
    if controller == "projection":
        return rock.ProjectionController()
    if controller == "policy":
        import train
        return train.load_policy(train.SHIPPED_POLICY)
    if controller == "int8":
        import deploy
        return deploy.Int8Policy(deploy.SHIPPED_MODEL)
    raise ValueError(
        f"controller={controller!r} must be 'projection', 'policy', 'int8' or a callable "
        "obs -> action"
    )


def run(controller="projection", terrain="flat", seed=0, plot=True, time_limit_s=300.0,
        out_dir=None, randomize=False) -> dict:
    """One lap. Returns its figures, the path (N, 2), the cross-track error along it and (plot) the
    figure and its file."""
    name = controller if isinstance(controller, str) else type(controller).__name__
    controller = make_controller(controller)
    env = rock.RockEnv(
        terrain=terrain, randomize=randomize, coast_steps=0, command_period_s=None, max_lean_deg=0.0
    )
    try:
        obs, info = env.reset(
            seed=seed, options={"position": CORNERS[0], "yaw": 0.0, "command": (1.0, 0.0)}
        )
        if hasattr(controller, "reset"):
            controller.reset()
        target, path, completed = 1, [info["position"][:2]], False
        steps = int(round(time_limit_s / env.params.control_period_s))
        for step in range(steps):
            position = info["position"][:2]
            if np.linalg.norm(CORNERS[target % 4] - position) < SWITCH_RADIUS_M:
                if target == 4:
                    completed = True
                    break
                target += 1
            env.set_command(CORNERS[target % 4] - position)
            obs, _, terminated, _, info = env.step(controller(obs))
            path.append(info["position"][:2])
            if terminated:
                break
        time_s = len(path[1:]) * env.params.control_period_s
    finally:
        env.close()
    path = np.array(path)
    errors = cross_track_m(path)
    straight = errors[on_straights(path)]
    perimeter = 2 * (3.0 + 2.0)
    result = {
        "controller": name,
        "terrain": terrain,
        "completed": completed,
        "time_s": round(time_s, 2),
        "mean_speed_m_s": round(perimeter / time_s, 4) if completed else 0.0,
        "path_length_m": round(float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum()), 3),
        "corners_reached": target - 1 + completed,
        "cross_track_rms_m": round(float(np.sqrt(np.mean(errors**2))), 4),
        "cross_track_max_m": round(float(errors.max()), 4),
        "cross_track_rms_straights_m": (  # nan if the path never left the corners
            round(float(np.sqrt(np.mean(straight**2))), 4) if len(straight) else float("nan")
        ),
    }
    print(result)
    result["path"], result["cross_track_m"] = path, errors
    if plot:
        import matplotlib.pyplot as plt
        fig, ax = plt.subplots(figsize=(6, 4.5))
        closed = np.vstack([CORNERS, CORNERS[:1]])
        ax.plot(
            closed[:, 0], closed[:, 1], color="tab:blue", lw=6, alpha=0.4, label="target (tape)"
        )
        ax.plot(path[:, 0], path[:, 1], color="goldenrod", lw=1.5, label="robot path")
        ax.plot(*path[0], "ko", label="start")
        ax.set_aspect("equal")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        status = (
            f"{result['time_s']:.1f} s, {result['mean_speed_m_s']:.2f} m/s"
            if completed
            else "not completed"
        )
        ax.set_title(
            f"{name}, {terrain}: {status}, cross-track RMS {result['cross_track_rms_m']:.2f} m"
        )
        ax.legend(loc="upper right", fontsize=8)
        result["figure"] = fig
        result["plot"] = examples.save(fig, out_dir, "rectangle", f"rectangle_{name}_{terrain}.png")
    return result


if __name__ == "__main__":
    parser = examples.cli(__doc__)
    parser.add_argument(
        "controller", nargs="?", default="projection", choices=["projection", "policy", "int8"]
    )
    parser.add_argument("--terrain", default="flat", choices=["flat", "rough"])
    args = parser.parse_args()
    examples.script_backend()
    run(
        args.controller,
        args.terrain,
        seed=args.seed,
        out_dir=examples.DOCS if args.docs else args.out_dir,
    )
