"""The dial: one policy swept over the stick's deflection, speed on rough ground against the
rectangle's cross-track on flat ground, with the projection controller's point and plain PPO's.

    python examples/gaits.py runs/gaits/checkpoint.pt --plain runs/ppo/checkpoint.pt
    python examples/gaits.py runs/gaits/checkpoint.pt --sticks 0.5,1 --episodes 400 --laps 20

Each stick setting s is scored as compare.py scores a controller: velocity along the command on
rough ground with randomisation (held-out episodes from compare.HELD_OUT_SEED, commands of length
s; a fixed deflection draws nothing, so every s meets the same terrain, dynamics and directions and
is paired with the controller episode by episode), and laps of the rectangle with the tape
operator at deflection s (seeds 0 to laps - 1). The projection controller uses the command's
direction only, so it is one point; plain PPO is scored at full stick. Along the dial the
operator chooses where on the speed-precision line to be.
"""
import functools
import multiprocessing

if __name__ == "__main__":  # a run starts here: pin the CPU kernels before numpy and torch load
    import cpu; cpu.pin()  # noqa: E702
import numpy as np

import agent
import examples
import robot
import rock
from examples import compare

DEFAULT_STICKS = (robot.STICK_PRECISE, 0.625, 0.75, 0.875, robot.STICK_FULL)


def score(name, make_controller, stick, episodes, laps, first_seed, recovery=True) -> dict:
    """One controller at one deflection: rough-ground v.d and the tape lap figures, with stall
    recovery unless recovery is False."""
    controller = make_controller()
    tracking = compare.evaluate_tracking(controller, episodes=episodes, seed=first_seed,
                                         stick=stick, recovery=recovery)
    lap = compare.rectangle_summary(controller, range(laps), operator="tape", stick=stick,
                                    recovery=recovery)
    return {"name": name, "stick": stick, "velocity_along_m_s": tracking["velocity_along_m_s"],
            "velocity_standard_error": tracking["velocity_along_standard_error"],
            "per_episode": tracking["per_episode_velocity_along_m_s"],
            "laps": lap["completed"], "lap_time_s": lap["mean_time_s"],
            "cross_track_rms_m": lap["mean_cross_track_rms_m"]}


def run(checkpoint, plain=None, sticks=DEFAULT_STICKS, episodes=100, laps=5,
        first_seed=compare.HELD_OUT_SEED, jobs=2, out_dir=None, plot=True,
        recovery=True) -> dict:
    """Scores the policy at each deflection, the controller and (plain: a checkpoint) plain PPO;
    returns the points, the table and (plot) the figure and its file."""
    for s in sticks:
        examples.check_stick(s)
    policy = functools.partial(agent.load_policy, checkpoint)
    tasks = [("policy", policy, s, episodes, laps, first_seed, recovery) for s in sticks]
    tasks.append(("projection", robot.ProjectionController, robot.STICK_FULL, episodes, laps,
                  first_seed, recovery))
    if plain:
        tasks.append(("plain PPO", functools.partial(agent.load_policy, plain), robot.STICK_FULL,
                      episodes, laps, first_seed, recovery))
    with multiprocessing.get_context("spawn").Pool(jobs) as pool:
        points = pool.starmap(score, tasks)
    projection = next(p for p in points if p["name"] == "projection")
    lines = ["| controller | stick | v.d rough+DR (m/s) | paired with the controller (m/s) | "
             f"tape laps ({laps} seeds) | lap time (s) | cross-track RMS (m) |",
             "|---|---|---|---|---|---|---|"]
    for p in points:
        d = np.array(p["per_episode"]) - np.array(projection["per_episode"])   # (episodes,)
        paired = (f"{d.mean():+.4f} +- {d.std() / np.sqrt(max(1, len(d) - 1)):.4f}"
                  if p is not projection else "")
        lines.append(f"| {p['name']} | {p['stick']} | {p['velocity_along_m_s']:.3f} +- "
                     f"{p['velocity_standard_error']:.3f} | {paired} | {p['laps']} | "
                     f"{p['lap_time_s']} | {p['cross_track_rms_m']} |")
    table = "\n".join(lines)
    print(f"rough: {episodes} episodes from seed {first_seed} (the same terrain, dynamics and "
          "directions at every stick: paired)\n" + table)
    result = {"points": points, "table": table}
    if plot:
        result.update(_plot(points, out_dir))
    return result


def _plot(points, out_dir) -> dict:
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(6.5, 4.5))
    dial = [p for p in points if p["name"] == "policy"]
    ax.plot([p["cross_track_rms_m"] for p in dial], [p["velocity_along_m_s"] for p in dial],
            "o-", color="tab:blue", label="one policy, the stick swept")
    for p in dial:
        ax.annotate(f"stick {p['stick']:g}", (p["cross_track_rms_m"], p["velocity_along_m_s"]),
                    textcoords="offset points", xytext=(6, -10), fontsize=8)
    for name, style in (("projection", "ks"), ("plain PPO", "r^")):
        for p in (p for p in points if p["name"] == name):
            ax.errorbar(p["cross_track_rms_m"], p["velocity_along_m_s"],
                        yerr=p["velocity_standard_error"], fmt=style, label=name)
    for p in dial:
        ax.errorbar(p["cross_track_rms_m"], p["velocity_along_m_s"],
                    yerr=p["velocity_standard_error"], fmt="none", ecolor="tab:blue")
    ax.set_xlabel("rectangle, tape operator: cross-track RMS on flat ground (m)")
    ax.set_ylabel("v.d on rough ground + DR (m/s)")
    ax.set_title("The operator's dial: speed (up) against precision (left)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="lower right")
    return {"figure": fig, "plot": examples.save(fig, out_dir, "gaits", "gaits.png")}


if __name__ == "__main__":
    parser = examples.cli(__doc__, seed=False)
    parser.add_argument("checkpoint", help="the policy trained with both gaits")
    parser.add_argument("--plain", default=None, help="a plain PPO checkpoint to place beside it")
    parser.add_argument("--sticks", default=",".join(f"{s:g}" for s in DEFAULT_STICKS),
                        help="comma-separated deflections from the precise stick to full")
    parser.add_argument("--episodes", type=int, default=100, help="rough-ground episodes each")
    parser.add_argument("--laps", type=int, default=5, help="rectangle seeds each (0 to N-1)")
    parser.add_argument("--first-seed", type=int, default=compare.HELD_OUT_SEED)
    parser.add_argument("--jobs", type=int, default=2, help="processes (one per core)")
    examples.recovery_flag(parser)
    args = parser.parse_args()
    try:
        sticks = tuple(float(s) for s in args.sticks.split(","))
    except ValueError:
        parser.error(f"--sticks {args.sticks!r}: comma-separated numbers")
    if args.episodes < 1 or args.laps < 1:
        parser.error(f"--episodes {args.episodes} and --laps {args.laps} must be at least 1")
    examples.script_backend()
    try:
        run(args.checkpoint, args.plain, sticks, args.episodes, args.laps, args.first_seed,
            args.jobs, out_dir=examples.DOCS if args.docs else args.out_dir,
            recovery=args.recovery)
    except ValueError as error:
        parser.error(str(error))
