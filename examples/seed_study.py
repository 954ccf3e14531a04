"""A recipe trained with several seeds, each scored against the projection controller.

    python examples/seed_study.py --seeds 5 -- --total-steps 600000     # plain PPO (train.py)
    python examples/seed_study.py --recipe --seeds 5 -- --warm-start-steps 200000 --imitation-coef 1

Everything after -- is the training command's flags (train.py's, or recipe.py's with --recipe).
Seed k trains into runs/seed_study/seed_k (a finished run is not trained again) and is scored by
compare.py: rough ground with DR, paired with the projection controller on held-out episodes from
--first-seed (robot i of a run is first reset with seed + 1000 i, so 200001 on is clear of every
run here), and the rectangle on flat ground (seeds 0-4) with both operators. The table goes to
runs/seed_study/table.md. --sticks 0.5,1 scores each seed at the precise stick and at full stick
(compare.py --stick) for a policy trained with both gaits.
"""
import argparse
import functools
import os

if __name__ == "__main__":  # a run starts here: pin the CPU kernels before numpy and torch load
    import cpu; cpu.pin()  # noqa: E702
import agent
import examples
import robot
import rock
import train
from examples import compare


def study_table(rows) -> str:
    """The markdown table of a study: one row per training seed."""
    lines = ["| seed | stick | steps | wall (min) | v.d policy / projection (m/s) | paired v.d "
             "(m/s) | paired heading (deg) | rectangle, tape: done, time (s), cross-track (m) | "
             "rectangle, corners: done, time (s), cross-track (m) |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        (dv, sv), (dh, sh) = r["paired_velocity"], r["paired_heading"]
        laps = [f"{c['completed']}, {c['mean_time_s']}, {c['mean_cross_track_rms_m']} / "
                f"{p['completed']}, {p['mean_time_s']}, {p['mean_cross_track_rms_m']}"
                for c, p in ((r["policy_laps"][op], r["projection_laps"][op])
                             for op in (op + ("" if r["recovery"] else compare.NO_RECOVERY)
                                        for op in ("tape", "corners")))]
        lines.append(f"| {r['seed']} | {r['stick']} | {r['steps']} | {r['elapsed_s'] / 60:.1f} | "
                     f"{r['policy_velocity']:.3f} / {r['projection_velocity']:.3f} | "
                     f"{dv:+.4f} +- {sv:.4f} | {dh:+.2f} +- {sh:.2f} | {laps[0]} | {laps[1]} |")
    lines.append("(rectangle cells: the policy / the projection controller)")
    return "\n".join(lines)


def run(train_args=(), seeds=range(5), use_recipe=False, episodes=400,
        first_seed=compare.HELD_OUT_SEED, rectangle_seeds=range(5), out_dir="runs/seed_study",
        jobs=2, sticks=(robot.STICK_FULL,), recovery=True) -> dict:
    """Trains each seed and scores it at each stick deflection, both controllers with stall
    recovery unless recovery is False; returns the rows and the table (also written to
    table.md)."""
    import recipe
    rows = []
    os.makedirs(out_dir, exist_ok=True)
    for seed in seeds:
        run_dir = os.path.join(out_dir, f"seed_{seed}")
        checkpoint = os.path.join(run_dir, "checkpoint.pt")
        args = [*train_args, "--seed", str(seed), "--run-dir", run_dir]
        done = os.path.exists(checkpoint) and agent.load_checkpoint(checkpoint)["steps"] >= \
            train.TrainConfig(**_config_args(train_args)).total_steps
        if not done:
            if use_recipe:
                recipe.main(args)
            else:
                train.train(train.TrainConfig(**_config_args(args)))
        state = agent.load_checkpoint(checkpoint)
        controllers = {"projection": robot.ProjectionController,
                       "policy": functools.partial(agent.load_policy, checkpoint)}
        for stick in sticks:
            results = compare.run(controllers, episodes=episodes, seeds=rectangle_seeds,
                                  jobs=jobs, first_seed=first_seed, stick=stick,
                                  recovery=recovery, both_ways=False)   # the table's laps
            paired = compare.paired_difference(results, "policy")
            rows.append({"seed": seed, "stick": stick, "steps": state["steps"],
                         "recovery": recovery,
                         "elapsed_s": state["elapsed_s"],
                         "policy_velocity": results["policy"]["velocity_along_m_s"],
                         "projection_velocity": results["projection"]["velocity_along_m_s"],
                         "paired_velocity": paired["velocity_along_m_s"],
                         "paired_heading": paired["heading_error_deg"],
                         "policy_laps": results["policy"]["rectangle"],
                         "projection_laps": results["projection"]["rectangle"]})
        table = study_table(rows)
        with open(os.path.join(out_dir, "table.md"), "w") as f:      # after every seed: progress
            f.write(table + "\n")
        print(table, flush=True)
    return {"rows": rows, "table": table}


def _config_args(flags) -> dict:
    """train.py's flags (a list) as TrainConfig keyword arguments, as its command line parses
    them."""
    parser = argparse.ArgumentParser()
    train.add_config_flags(parser, train.TrainConfig)
    known, _ = parser.parse_known_args(list(flags))
    return vars(known)


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, default=5, help="training seeds 0..N-1 (default 5)")
    parser.add_argument("--seed", type=int, default=0, help="the first training seed (default 0)")
    parser.add_argument("--recipe", action="store_true", help="train with recipe.py, not train.py")
    parser.add_argument("--episodes", type=int, default=400, help="held-out episodes per seed")
    parser.add_argument("--first-seed", type=int, default=compare.HELD_OUT_SEED,
                        help=f"first held-out episode (default {compare.HELD_OUT_SEED})")
    parser.add_argument("--out-dir", default="runs/seed_study")
    parser.add_argument("--sticks", default=str(robot.STICK_FULL),
                        help="comma-separated stick deflections to score each seed at, from "
                        f"{robot.STICK_PRECISE} to {robot.STICK_FULL} (default {robot.STICK_FULL})")
    parser.add_argument("train_args", nargs=argparse.REMAINDER, help="-- then the training flags")
    examples.recovery_flag(parser)
    args = parser.parse_args()
    try:
        sticks = tuple(float(s) for s in args.sticks.split(","))
    except ValueError:
        parser.error(f"--sticks {args.sticks!r}: comma-separated numbers")
    for s in sticks:
        try:
            examples.check_stick(s, "--sticks")
        except ValueError as error:
            parser.error(str(error))
    flags = args.train_args[1:] if args.train_args[:1] == ["--"] else args.train_args
    os.makedirs(args.out_dir, exist_ok=True)
    run(flags, range(args.seed, args.seed + args.seeds), args.recipe, args.episodes,
        args.first_seed, out_dir=args.out_dir, sticks=sticks, recovery=args.recovery)
