"""The projection controller (paper eq. 1-2) rolling ROCK toward eight directions, each from rest.

    python examples/projection_demo.py        # writes runs/projection_demo/projection_demo.png
"""
import math

if __name__ == "__main__":  # a run starts here: pin the CPU kernels before numpy and torch load
    import cpu; cpu.pin()  # noqa: E702
import numpy as np

import examples
import robot
import rock

MISS_DEG = 45.0
"""A run whose motion points more than this far from its command missed it."""


def run(plot=True, seconds=4.0, directions=8, terrain="flat", seed=0, out_dir=None) -> dict:
    """Each run starts lying still with its rolling direction along +x and commands one direction.
    Returns each run's figures, the paths (N, 2) and (plot) the figure and its file."""
    env = rock.RockEnv(terrain=terrain, coast_steps=0, command_period_s=None, max_lean_deg=0.0)
    paths, results = [], []
    try:
        for k in range(directions):
            angle = 2 * math.pi * k / directions
            command = np.array([math.cos(angle), math.sin(angle)])
            obs, info = env.reset(
                seed=seed + k, options={"command": command, "yaw": 0.0, "motor_angle": 0.0}
            )
            controller = robot.ProjectionController()
            path = [info["position"][:2]]
            for _ in range(int(seconds / env.params.control_period_s)):
                obs, _, terminated, _, info = env.step(controller(obs))
                path.append(info["position"][:2])
                if terminated:
                    break
            path = np.array(path)
            moved = path[-1] - path[0]
            error = math.degrees(
                abs(math.atan2(moved[0] * command[1] - moved[1] * command[0], moved @ command))
            )
            results.append(
                {
                    "command_deg": round(math.degrees(angle)),
                    "distance_m": round(float(np.linalg.norm(moved)), 3),
                    "along_m": round(float(moved @ command), 3),
                    "direction_error_deg": round(error, 1),
                    "missed": bool(error > MISS_DEG),
                }
            )
            print(results[-1])
            paths.append(path)
    finally:
        env.close()
    out = {"runs": results, "paths": paths}
    if plot:
        import matplotlib.pyplot as plt
        fig, ax = plt.subplots(figsize=(6.5, 6.5))
        for path, result in zip(paths, results):
            missed = result["direction_error_deg"] > MISS_DEG
            label = f"{result['command_deg']} deg" + (
                f": missed by {result['direction_error_deg']:.0f} deg" if missed else "")
            line, = ax.plot(path[:, 0], path[:, 1], lw=2.5 if missed else 1.5, label=label,
                            ls="--" if missed else "-")
            a = math.radians(result["command_deg"])
            ax.annotate("", xy=(0.5 * math.cos(a), 0.5 * math.sin(a)), xytext=(0, 0),
                        arrowprops={"arrowstyle": "->", "color": line.get_color(), "alpha": 0.6})
            if missed:
                ax.plot(*path[-1], "x", color=line.get_color(), ms=10, mew=2)
        ax.set_aspect("equal")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.set_title(f"projection controller, {seconds:.0f} s from rest toward each command "
                     "(arrows)\ndashed, x: missed by more than 45 deg. Each starts with its motor "
                     "axis along y: it must\nturn for a command off the x axis, and a command "
                     "along y meets eq. (2)'s singularity (DESIGN.md)", fontsize=8)
        ax.legend(fontsize=7, loc="lower left")
        out["figure"] = fig
        out["plot"] = examples.save(fig, out_dir, "projection_demo", "projection_demo.png")
    return out


if __name__ == "__main__":
    args = examples.cli(__doc__).parse_args()
    examples.script_backend()
    run(seed=args.seed, out_dir=examples.DOCS if args.docs else args.out_dir)
