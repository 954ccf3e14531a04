"""The held-out comparison: projection controller against the learned policy (and its int8 model).

    python examples/compare.py                         # shipped policy and int8 model
    python examples/compare.py runs/ship/checkpoint.pt # another checkpoint (float only)

Tracking: evaluate_tracking on rough terrain with domain randomisation, held-out seeds from
--first-seed (200001: training resets robot i first with seed + 1000 i, plus the iteration on a
resume, so no run here reaches it), mean velocity along the command +- its standard error over
episodes, and each policy minus the projection controller paired episode
by episode on the same seeds. The rectangle: seeds 0-4 on flat ground (--rectangle-seeds N: 0 to
N-1; the robot's random start roll and pendulum angle change each run), the mean time of the
completed runs and the mean cross-track RMS. --jobs 2 evaluates two controllers at a time. Every
controller runs inside stall recovery (robot.StallRecovery; --no-recovery: without), and the
rectangle is driven both with and without it.
"""
import functools
import math
import multiprocessing
import os

if __name__ == "__main__":  # a run starts here: pin the CPU kernels before numpy and torch load
    import cpu; cpu.pin()  # noqa: E702
import numpy as np

import examples
import robot
import rock
from examples import rectangle

NO_RECOVERY = ", no recovery"
"""evaluate's rectangle key suffix for the laps without stall recovery ("tape, no recovery")."""
HELD_OUT_SEED = 200_001
"""The first held-out episode: training resets robot i of a run first with seed + 1000 i (plus the
iteration on a resume), so no robot of any run here starts from a seed this high."""


def evaluate_tracking(controller, episodes: int = 10, seed: int = HELD_OUT_SEED,
                      terrain: str = "rough", randomize: bool = True, settle_s: float = 1.0,
                      episode_s: float = 10.0, params: robot.RockParams | None = None,
                      stick: float = robot.STICK_FULL, recovery: bool = True) -> dict:
    """The held-out score: episodes of random commands (resampled every 3-5 s) at the stick's
    deflection stick (from robot.STICK_PRECISE to 1), no forced coasting, the controller wrapped in
    robot.StallRecovery unless recovery is False (its kicks per episode: "stall_kicks").

    After settle_s following each new command: mean velocity along the command (m/s), mean absolute
    heading error of the velocity (deg, over samples faster than 2 cm/s), and the fraction of
    samples within 30 deg of the command. Per-episode means too, for paired comparisons
    (examples/compare.py)."""
    if not (isinstance(episodes, int) and episodes >= 1):
        raise ValueError(f"episodes={episodes!r} must be an integer >= 1")
    env = rock.RockEnv(params=params, terrain=terrain, randomize=randomize, coast_steps=0,
                       episode_s=episode_s, stick_range=(stick, stick))
    controller = robot.StallRecovery(controller) if recovery else controller
    kicks = []
    along, heading, within, moving, per_episode, per_episode_heading = [], [], [], [], [], []
    try:
        for episode in range(episodes):
            first, first_heading = len(along), len(heading)
            obs, info = env.reset(seed=seed + episode)
            if hasattr(controller, "reset"):
                controller.reset()
            command, since, truncated = info["command"], 0.0, False
            while not truncated:
                obs, _, terminated, truncated, info = env.step(controller(obs))
                if terminated:
                    break
                changed = not np.array_equal(info["command"], command)
                since = 0.0 if changed else since + env.params.control_period_s
                command = info["command"]
                if since < settle_s:
                    continue
                v = info["velocity"][:2]
                speed = float(np.linalg.norm(v))
                angle = math.degrees(
                    abs(math.atan2(v[0] * command[1] - v[1] * command[0], v @ command))
                )
                along.append(float(v @ command))
                within.append(speed > 0.02 and angle <= 30.0)
                moving.append(speed > 0.02)
                if speed > 0.02:
                    heading.append(angle)
            kicks.append(controller.fired if recovery else 0)
            per_episode.append(float(np.mean(along[first:])) if len(along) > first else 0.0)
            per_episode_heading.append(float(np.mean(heading[first_heading:]))
                                       if len(heading) > first_heading else float("nan"))
    finally:
        env.close()
    spread = float(np.std(per_episode) / np.sqrt(max(1, len(per_episode) - 1)))
    return {
        "velocity_along_m_s": float(np.mean(along)),
        "heading_error_deg": float(np.mean(heading)),
        "velocity_along_standard_error": spread,
        "within_30deg": float(np.mean(within)),
        "moving_fraction": float(np.mean(moving)),
        "per_episode_velocity_along_m_s": per_episode,
        "per_episode_heading_error_deg": per_episode_heading,
        "samples": len(along),
        "stall_kicks": float(np.mean(kicks)),
        "episodes": episodes,
        "terrain": terrain,
        "randomize": randomize,
    }


def rectangle_summary(controller, seeds, terrain="flat", operator="tape",
                      stick=robot.STICK_FULL, recovery=True) -> dict:
    """Laps on the given seeds: completed, mean time of the completed ones, mean cross-track RMS
    (the whole lap and the straights alone), and the runs."""
    runs = [rectangle.run(controller, terrain=terrain, seed=s, plot=False, operator=operator,
                          stick=stick, recovery=recovery) for s in seeds]
    for r in runs:
        r.pop("path"), r.pop("cross_track_m")
    done = [r for r in runs if r["completed"]]
    straights = [r["cross_track_rms_straights_m"] for r in runs]
    return {"completed": f"{len(done)}/{len(runs)}",
            "mean_time_s": round(float(np.mean([r["time_s"] for r in done])), 1) if done else None,
            "mean_cross_track_rms_m": round(float(np.mean([r["cross_track_rms_m"]
                                                           for r in runs])), 3),
            "mean_cross_track_rms_straights_m": round(float(np.nanmean(straights)), 3),
            "runs": runs}


def evaluate(name, make_controller, episodes, seeds, first_seed=HELD_OUT_SEED,
             stick=robot.STICK_FULL, recovery=True, both_ways=True) -> tuple:
    """One controller's tracking score (with stall recovery unless recovery is False) and its
    rectangle laps with both operators, with recovery and without (both_ways; else as recovery
    says), at the stick's deflection stick; make_controller() builds it (in a worker process)."""
    controller = make_controller()
    score = evaluate_tracking(controller, episodes=episodes, seed=first_seed, terrain="rough",
                              randomize=True, stick=stick, recovery=recovery)
    laps = {op + ("" if on else NO_RECOVERY): rectangle_summary(controller, seeds, operator=op,
                                                                stick=stick, recovery=on)
            for on in ((True, False) if both_ways else (recovery,)) for op in ("tape", "corners")}
    return name, {**score, "rectangle": laps}


def paired_difference(results, name, baseline="projection") -> dict:
    """name minus baseline, episode by episode on the same seeds: mean +- standard error of the
    differences.
    Both meet the same terrain, dynamics and commands, so it is tighter than the two rows' errors
    combined (on 200 episodes by about a third: the chaotic closed loop soon makes two runs of one
    seed differ)."""
    out = {}
    for key in ("per_episode_velocity_along_m_s", "per_episode_heading_error_deg"):
        d = np.array(results[name][key]) - np.array(results[baseline][key])  # (episodes,)
        d = d[np.isfinite(d)]
        out[key.removeprefix("per_episode_")] = (
            float(d.mean()),
            float(d.std() / np.sqrt(max(1, len(d) - 1))),
        )
    return out


def shipped_controllers(checkpoint=None) -> dict:
    """The controller and a policy (checkpoint, or the shipped one with its int8 model when the
    deploy extra is installed)."""
    import agent
    chosen = {"projection": robot.ProjectionController,
              "policy": functools.partial(agent.load_policy, checkpoint or agent.SHIPPED_POLICY)}
    if checkpoint is None:
        try:
            import deploy
        except ModuleNotFoundError as missing:
            print(f"int8 left out: {missing}")
        else:
            chosen["int8"] = functools.partial(deploy.Int8Policy, deploy.SHIPPED_MODEL)
    return chosen


def run(controllers=None, episodes=20, seeds=range(5), jobs=1,
        first_seed=HELD_OUT_SEED, stick=robot.STICK_FULL, recovery=True, both_ways=True) -> dict:
    """controllers: name -> a function that builds the controller (picklable, for jobs > 1
    processes).
    Tracking episodes use seeds first_seed .. first_seed + episodes - 1; the rectangle, seeds;
    both at the stick's deflection stick; the tracking with stall recovery unless recovery is
    False, the rectangle both ways (both_ways; else as recovery says)."""
    examples.check_stick(stick)
    controllers = controllers or shipped_controllers()
    seeds = list(seeds)
    tasks = [(name, make, episodes, seeds, first_seed, stick, recovery, both_ways)
             for name, make in controllers.items()]
    if jobs > 1:
        with multiprocessing.get_context("spawn").Pool(jobs) as pool:
            results = dict(pool.starmap(evaluate, tasks))
    else:
        results = dict(evaluate(*task) for task in tasks)
    print(f"stick {stick}, stall recovery {'on' if recovery else 'off'}\n| controller | v.d "
          f"rough+DR (m/s), {episodes} episodes from seed {first_seed} | heading error (deg) | "
          "within 30 deg | stall kicks per episode |\n|---|---|---|---|---|")
    for name, r in results.items():
        print(f"| {name} | {r['velocity_along_m_s']:.3f} +- "
              f"{r['velocity_along_standard_error']:.3f} | {r['heading_error_deg']:.1f} | "
              f"{r['within_30deg']:.2f} | {r['stall_kicks']:.2f} |")
    print(f"\n| controller | operator | rectangle completed (seeds {seeds[0]}-{seeds[-1]}) | "
          "mean time (s) | cross-track RMS (m) | on the straights (m) |\n|---|---|---|---|---|---|")
    for name, r in results.items():
        for operator, c in r["rectangle"].items():
            print(f"| {name} | {operator} | {c['completed']} | {c['mean_time_s']} | "
                  f"{c['mean_cross_track_rms_m']} | {c['mean_cross_track_rms_straights_m']} |")
    print(f"(straights: path points farther than {rectangle.CORNER_ZONE_M} m from every corner)")
    for name in results:
        if name != "projection" and "projection" in results:
            d = paired_difference(results, name)
            (dv, sv), (dh, sh) = d["velocity_along_m_s"], d["heading_error_deg"]
            print(
                f"{name} - projection, paired over the same {episodes} episodes: "
                f"v.d {dv:+.4f} +- {sv:.4f} m/s, "
                f"heading {dh:+.2f} +- {sh:.2f} deg"
            )
    return results


if __name__ == "__main__":
    import argparse

    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument(
        "checkpoint", nargs="?", help="a checkpoint instead of the shipped policy and int8 model"
    )
    parser.add_argument("--episodes", type=int, default=20, help="tracking episodes per controller")
    parser.add_argument(
        "--only", default="", help="comma-separated subset of projection,policy,int8"
    )
    parser.add_argument("--jobs", type=int, default=1,
                        help="controllers evaluated in parallel processes (one per core)")
    parser.add_argument(
        "--first-seed",
        type=int,
        default=HELD_OUT_SEED,
        help=f"seed of the first tracking episode (default {HELD_OUT_SEED}: held out, no training "
        "robot of any run here was reset with a seed from there on)",
    )
    parser.add_argument(
        "--rectangle-seeds", type=int, default=5, help="rectangle runs per controller, seeds 0..N-1"
    )
    parser.add_argument("--seed", type=int, default=0, help="first rectangle seed (default 0)")
    parser.add_argument("--stick", type=examples.stick_arg, default=robot.STICK_FULL,
                        help=f"the stick's deflection, {robot.STICK_PRECISE} (the precise gait) to "
                        f"{robot.STICK_FULL} (default, the fast one)")
    examples.recovery_flag(parser)
    args = parser.parse_args()
    if args.rectangle_seeds < 1:
        parser.error(f"--rectangle-seeds {args.rectangle_seeds}: must be at least 1")
    if args.episodes < 1:
        parser.error(f"--episodes {args.episodes}: must be at least 1")
    if args.checkpoint and not os.path.exists(args.checkpoint):
        parser.error(f"checkpoint {args.checkpoint} does not exist")
    chosen = shipped_controllers(args.checkpoint)
    if args.only:
        unknown = set(args.only.split(",")) - set(chosen)
        if unknown:
            parser.error(f"--only {args.only}: {sorted(unknown)} not among {sorted(chosen)}")
        chosen = {name: chosen[name] for name in args.only.split(",")}
    run(
        chosen,
        episodes=args.episodes,
        seeds=range(args.seed, args.seed + args.rectangle_seeds),
        jobs=args.jobs,
        first_seed=args.first_seed,
        stick=args.stick,
        recovery=args.recovery,
    )
