"""Policies trained two ways, scored on the same held-out episodes, each against the first: the
lessons of reward design, domain randomisation and observation design (docs/concepts/).

    python examples/ablation.py policies/lessons/plain.pt policies/lessons/no_randomize.pt
    python examples/ablation.py A.pt B.pt --randomize both --episodes 100 --jobs 2

Each policy (and the projection controller, for scale) drives examples/compare.py's tracking
episodes on rough ground at full stick from seed 200001, with domain randomisation, without it
(the nominal robot) or both ways; no stall recovery, so the score is what training made (as
examples/seed_study.py scores). The paired difference from the first policy, episode by episode,
comes with its standard error.
"""
import multiprocessing
import os
import time

if __name__ == "__main__":  # a run starts here: pin the CPU kernels before numpy and torch load
    import cpu; cpu.pin()  # noqa: E702
import numpy as np

import robot
from examples import compare

RANDOMIZE = {"on": (True,), "off": (False,), "both": (True, False)}
"""--randomize: the conditions scored, domain randomisation on and/or off."""


def score(name, episodes, randomize, first_seed) -> tuple:
    """One controller's tracking episodes: "projection" or a policy file (in a worker process)."""
    import agent
    began = time.time()
    controller = robot.ProjectionController() if name == "projection" else agent.load_policy(name)
    result = compare.evaluate_tracking(controller, episodes=episodes, seed=first_seed,
                                       randomize=randomize, recovery=False)
    print(f"scored {name}, randomisation {'on' if randomize else 'off'}: {episodes} episodes in "
          f"{time.time() - began:.0f} s", flush=True)                         # progress
    return (name, randomize), result


def run(paths, episodes=100, conditions=(True,), first_seed=compare.HELD_OUT_SEED,
        jobs=1) -> dict:
    """{(name, randomize): evaluate_tracking's result} for the projection controller and each
    policy file in paths; prints the table, each policy minus paths[0] paired."""
    names = ["projection", *paths]
    tasks = [(name, episodes, on, first_seed) for on in conditions for name in names]
    if jobs > 1:
        with multiprocessing.get_context("spawn").Pool(jobs) as pool:
            results = dict(pool.starmap(score, tasks))
    else:
        results = dict(score(*task) for task in tasks)
    heads = [f"randomisation {'on' if on else 'off'}" for on in conditions]
    print(f"rough ground, full stick, no stall recovery, {episodes} episodes from seed "
          f"{first_seed}; v.d (m/s) +- standard error, and minus {paths[0]} paired\n| controller | "
          + " | ".join(f"{h}: v.d | {h}: minus the first" for h in heads) + " |\n|---"
          + "|---|---" * len(conditions) + "|")
    for name in names:
        cells = []
        for on in conditions:
            r = results[(name, on)]
            cells.append(f"{r['velocity_along_m_s']:.3f} +- "
                         f"{r['velocity_along_standard_error']:.3f}")
            if name in paths[1:]:
                pair = {key: results[(key, on)] for key in (name, paths[0])}
                mean, error = compare.paired_difference(pair, name, paths[0])["velocity_along_m_s"]
                ratio = f" ({abs(mean) / error:.1f} SE)" if error > 0 else ""
                cells.append(f"{mean:+.3f} +- {error:.3f}{ratio}")
            else:
                cells.append("")
        print(f"| {name} | " + " | ".join(cells) + " |")
    return results


if __name__ == "__main__":
    import argparse

    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("policies", nargs="+", help="policy files or checkpoints; the first is the "
                        "baseline the others are paired against")
    parser.add_argument("--episodes", type=int, default=100, help="episodes per controller and "
                        "condition")
    parser.add_argument("--randomize", choices=sorted(RANDOMIZE), default="on",
                        help="domain randomisation in the scoring episodes: on, off or both")
    parser.add_argument("--first-seed", type=int, default=compare.HELD_OUT_SEED,
                        help="seed of the first episode (default: held out from every run here)")
    parser.add_argument("--jobs", type=int, default=1,
                        help="controllers scored in parallel processes (one per core)")
    args = parser.parse_args()
    if args.episodes < 2:
        parser.error(f"--episodes {args.episodes}: must be at least 2 (a standard error)")
    missing = [path for path in args.policies if not os.path.exists(path)]
    if missing:
        parser.error(f"no such policy file: {missing}")
    run(args.policies, args.episodes, RANDOMIZE[args.randomize], args.first_seed, args.jobs)
