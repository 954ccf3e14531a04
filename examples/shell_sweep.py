"""Does an uneven shell steer better? Steering authority of the projection controller from a sphere
to an exaggerated shell (the paper: a spherical shell "leaves few affordances for steering").

    python examples/shell_sweep.py       # prints the table, writes runs/shell_sweep/shell_sweep.png

For each shell: the time to turn 90 degrees while rolling (roll along +x for 2 s, then command +y;
the turn is done when the velocity has stayed within 30 degrees of +y for 0.5 s, counted from the
start of that stretch; 10 s means it never turned), over seeds 0-4, and the tracking score on flat
ground (compare.evaluate_tracking, 4 episodes).
"""

import math
from dataclasses import replace

if __name__ == "__main__":  # a run starts here: pin the CPU kernels before numpy and torch load
    import cpu; cpu.pin()  # noqa: E702
import numpy as np

import examples
import robot
import rock
import shell
from examples import compare

SHELLS = [("sphere", replace(shell.ShellParams(), half_length_m=0.0675, bulge=0.0, dent=0.0))] + [
    (f"{a:.0%}", replace(shell.ShellParams(), bulge=a, dent=a))
    for a in (0.0, 0.05, 0.1, 0.15, 0.2, 0.3)
]


def turn_time_s(params: robot.RockParams, seed: int, limit_s=10.0) -> tuple:
    env = rock.RockEnv(params=params, coast_steps=0, command_period_s=None, max_lean_deg=0.0)
    try:
        obs, info = env.reset(seed=seed, options={"yaw": 0.0, "command": (1.0, 0.0)})
        controller = robot.ProjectionController()
        for _ in range(int(2.0 / env.params.control_period_s)):
            obs, _, _, _, info = env.step(controller(obs))
        speed = float(np.linalg.norm(info["velocity"][:2]))
        env.set_command((0.0, 1.0))
        dt, since = env.params.control_period_s, None
        for k in range(int(limit_s / dt)):
            obs, _, terminated, _, info = env.step(controller(obs))
            v = info["velocity"][:2]
            aligned = np.linalg.norm(v) > 0.05 and math.degrees(abs(math.atan2(v[0], v[1]))) < 30.0
            since = (since if since is not None else k) if aligned else None
            if since is not None and (k - since + 1) * dt >= 0.5:
                return since * dt, speed
            if terminated:
                break
        return limit_s, speed
    finally:
        env.close()


def run(plot=True, seeds=range(5), episodes=4, out_dir=None) -> list:
    """One row per shell; with plot, a last row {"plot": path, "figure": fig}."""
    rows = []
    for name, shape in SHELLS:
        params = robot.RockParams(shape=shape)
        turns = [turn_time_s(params, seed) for seed in seeds]
        times = np.array([t for t, _ in turns])
        score = compare.evaluate_tracking(
            robot.ProjectionController(),
            episodes=episodes,
            seed=0,
            terrain="flat",
            randomize=False,
            params=params,
        )
        rows.append(
            {
                "shell": name,
                "bulge_dent": shape.bulge,
                "median_turn_s": float(np.median(times)),
                "turned": f"{int((times < 10.0).sum())}/{len(times)}",
                "speed_before_m_s": round(float(np.mean([s for _, s in turns])), 3),
                "velocity_along_m_s": round(score["velocity_along_m_s"], 3),
                "heading_error_deg": round(score["heading_error_deg"], 1),
            }
        )
        print(rows[-1])
    if plot:
        import matplotlib.pyplot as plt
        fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4))
        labels = [r["shell"] for r in rows]
        turned = [int(r["turned"].split("/")[0]) for r in rows]
        bars = ax1.bar(labels, turned, color=["grey"] + ["tab:orange"] * (len(rows) - 1),
                       label="runs that turned 90 deg within 10 s")
        for bar, r, k in zip(bars, rows, turned):            # what a turn took, or that none came
            text = f"{r['median_turn_s']:.1f} s" if r["median_turn_s"] < 10.0 else \
                "never" if k == 0 else "> 10 s"
            ax1.annotate(text, (bar.get_x() + bar.get_width() / 2, k), ha="center", va="bottom",
                         fontsize=8, xytext=(0, 2), textcoords="offset points")
        ax1.set_ylim(0, len(seeds) + 1)
        ax1.set_ylabel(f"turns while rolling (of {len(seeds)} runs)")
        ax1.set_xlabel("bulge = dent amplitude (sphere: the control)")
        ax1.legend(loc="upper left", fontsize=8, title="label: median time to turn",
                   title_fontsize=8)
        line1, = ax2.plot(labels, [r["velocity_along_m_s"] for r in rows], "o-",
                          label="velocity along the command (m/s)")
        ax2.set_ylabel("velocity along the command (m/s)")
        ax3 = ax2.twinx()
        line2, = ax3.plot(labels, [r["heading_error_deg"] for r in rows], "s--", color="tab:red",
                          label="heading error (deg)")
        ax3.set_ylabel("heading error (deg)")
        ax2.set_xlabel("shell")
        ax3.legend(handles=[line1, line2], loc="lower left", fontsize=8,
                   title=f"tracking, {episodes} episodes", title_fontsize=8)
        fig.suptitle("projection controller, flat ground: steering against shell unevenness")
        fig.tight_layout()
        rows.append({"plot": examples.save(fig, out_dir, "shell_sweep", "shell_sweep.png"),
                     "figure": fig})
    return rows


if __name__ == "__main__":
    parser = examples.cli(__doc__, seed=False)
    parser.add_argument("--seeds", type=int, default=5, help="turning runs per shell (default 5)")
    parser.add_argument("--seed", type=int, default=0, help="the first turning run's seed")
    parser.add_argument("--episodes", type=int, default=4, help="tracking episodes per shell")
    args = parser.parse_args()
    examples.script_backend()
    run(seeds=range(args.seed, args.seed + args.seeds), episodes=args.episodes,
        out_dir=examples.DOCS if args.docs else args.out_dir)
