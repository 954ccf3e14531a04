"""The held-out comparison: projection controller against the learned policy (and its int8 model).

    python examples/compare.py                         # shipped policy and int8 model
    python examples/compare.py runs/ship/checkpoint.pt # another checkpoint (float only)

Tracking: rock.evaluate_tracking on rough terrain with domain randomisation, seeds from --first-seed (50001;
training resets robot i first with seed + 1000 i, plus the iteration on a resume, so 64 robots reach up to about
64000; 70001 on is clear of every run's), mean velocity along the command +- its standard error over episodes, and
each policy minus the projection controller paired episode by episode on the same seeds. The rectangle: seeds 0-4 on
flat ground (--rectangle-seeds N: 0 to N-1; the robot's random start roll and pendulum angle change each run), the
mean time of the completed runs and the mean cross-track RMS. --jobs 2 evaluates two controllers at a time.
"""
import functools
import multiprocessing
import os
import sys

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
import rock  # noqa: E402
import rectangle  # noqa: E402


def rectangle_summary(controller, seeds, terrain="flat") -> dict:
    runs = [rectangle.run(controller, terrain=terrain, seed=s, plot=False) for s in seeds]
    done = [r for r in runs if r["completed"]]
    return {"completed": f"{len(done)}/{len(runs)}",
            "mean_time_s": round(float(np.mean([r["time_s"] for r in done])), 1) if done else None,
            "mean_cross_track_rms_m": round(float(np.mean([r["cross_track_rms_m"] for r in runs])), 3),
            "mean_cross_track_rms_straights_m": round(float(np.nanmean([r["cross_track_rms_straights_m"]
                                                                         for r in runs])), 3),
            "runs": runs}


def evaluate(name, make_controller, episodes, seeds, first_seed=50_001) -> tuple:
    """One controller's tracking score and rectangle runs; make_controller() builds it (in a worker process)."""
    controller = make_controller()
    score = rock.evaluate_tracking(controller, episodes=episodes, seed=first_seed, terrain="rough", randomize=True)
    return name, {**score, "rectangle": rectangle_summary(controller, seeds)}


def paired_difference(results, name, baseline="projection") -> dict:
    """name minus baseline, episode by episode on the same seeds: mean +- standard error of the differences.
    Both meet the same terrain, dynamics and commands, so it is tighter than the two rows' errors combined (on 200
    episodes by about a third: the chaotic closed loop soon makes two runs of one seed differ)."""
    out = {}
    for key in ("per_episode_velocity_along_m_s", "per_episode_heading_error_deg"):
        d = np.array(results[name][key]) - np.array(results[baseline][key])                     # (episodes,)
        d = d[np.isfinite(d)]
        out[key.removeprefix("per_episode_")] = (float(d.mean()), float(d.std() / np.sqrt(max(1, len(d) - 1))))
    return out


def shipped_controllers(checkpoint=None) -> dict:
    import deploy
    import train
    chosen = {"projection": rock.ProjectionController,
              "policy": functools.partial(train.load_policy, checkpoint or train.SHIPPED_POLICY)}
    if checkpoint is None:
        chosen["int8"] = functools.partial(deploy.Int8Policy, deploy.SHIPPED_MODEL)
    return chosen


def run(controllers=None, episodes=20, seeds=range(5), jobs=1, first_seed=50_001) -> dict:
    """controllers: name -> a function that builds the controller (picklable, for jobs > 1 processes).
    Tracking episodes use seeds first_seed .. first_seed + episodes - 1; the rectangle, seeds."""
    controllers = controllers or shipped_controllers()
    tasks = [(name, make, episodes, list(seeds), first_seed) for name, make in controllers.items()]
    if jobs > 1:
        with multiprocessing.get_context("spawn").Pool(jobs) as pool:
            results = dict(pool.starmap(evaluate, tasks))
    else:
        results = dict(evaluate(*task) for task in tasks)
    print(f"| controller | v.d rough+DR (m/s), {episodes} episodes from seed {first_seed} | heading error (deg) | "
          "within 30 deg | rectangle completed | mean time (s) | mean cross-track RMS (m) |")
    print("|---|---|---|---|---|---|---|")
    for name, r in results.items():
        c = r["rectangle"]
        print(f"| {name} | {r['velocity_along_m_s']:.3f} +- {r['velocity_along_standard_error']:.3f} | "
              f"{r['heading_error_deg']:.1f} | {r['within_30deg']:.2f} | "
              f"{c['completed']} | {c['mean_time_s']} | {c['mean_cross_track_rms_m']} |")
    straights = (f"{name} {r['rectangle']['mean_cross_track_rms_straights_m']} m" for name, r in results.items())
    print(f"rectangle cross-track RMS on the straights (farther than {rectangle.CORNER_ZONE_M} m from every corner): "
          + ", ".join(straights))
    for name in results:
        if name != "projection" and "projection" in results:
            d = paired_difference(results, name)
            (dv, sv), (dh, sh) = d["velocity_along_m_s"], d["heading_error_deg"]
            print(f"{name} - projection, paired over the same {episodes} episodes: v.d {dv:+.4f} +- {sv:.4f} m/s, "
                  f"heading {dh:+.2f} +- {sh:.2f} deg")
    return results


if __name__ == "__main__":
    import argparse
    parser = argparse.ArgumentParser(description="projection controller against the learned policy")
    parser.add_argument("checkpoint", nargs="?", help="a checkpoint instead of the shipped policy and int8 model")
    parser.add_argument("--episodes", type=int, default=20, help="tracking episodes per controller")
    parser.add_argument("--only", default="", help="comma-separated subset of projection,policy,int8")
    parser.add_argument("--jobs", type=int, default=1,
                        help="controllers evaluated in parallel processes (one per core)")
    parser.add_argument("--first-seed", type=int, default=50_001,
                        help="seed of the first tracking episode (50001; 70001 and above no training run has used)")
    parser.add_argument("--rectangle-seeds", type=int, default=5, help="rectangle runs per controller, seeds 0..N-1")
    args = parser.parse_args()
    if args.rectangle_seeds < 1:
        parser.error(f"--rectangle-seeds {args.rectangle_seeds}: must be at least 1")
    if args.episodes < 1:
        parser.error(f"--episodes {args.episodes}: must be at least 1")
    chosen = shipped_controllers(args.checkpoint)
    if args.only:
        unknown = set(args.only.split(",")) - set(chosen)
        if unknown:
            parser.error(f"--only {args.only}: {sorted(unknown)} not among {sorted(chosen)}")
        chosen = {name: chosen[name] for name in args.only.split(",")}
    run(chosen, episodes=args.episodes, seeds=range(args.rectangle_seeds), jobs=args.jobs, first_seed=args.first_seed)
