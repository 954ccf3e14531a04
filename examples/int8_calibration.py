"""How much the int8 export depends on its calibration set: each export variant calibrated on
1,000 observations of one terrain (one episode each of full and precise stick), checked on
deploy.py's held-out observations (both sticks, both terrains), against deploy.MAX_ERROR.

    python examples/int8_calibration.py                     # the shipped policy
    python examples/int8_calibration.py runs/ship/checkpoint.pt

deploy.py itself calibrates on both terrains and both sticks (4 episodes, seeds from 20000) and
holds out seeds from 30000; this asks what a narrower set costs, variant by variant. It needs the
deploy extra (TensorFlow and TFLite Micro); --help does not.
"""
import argparse

if __name__ == "__main__":  # a run starts here: pin the CPU kernels before numpy and torch load
    import cpu; cpu.pin()  # noqa: E702
import numpy as np

import agent
import robot

BOTH = (robot.STICK_FULL, robot.STICK_PRECISE)


def run(checkpoint=agent.SHIPPED_POLICY, samples=1000, seed=50_000) -> list:
    """Rows (calibration terrain, variant, mean and max action error on the held-out set, within
    deploy.MAX_ERROR); calibration: the first samples/2 observations of a full-stick and of a
    precise-stick episode on that terrain."""
    import deploy                      # the deploy extra: a clear message if it is not installed
    policy = agent.load_policy(checkpoint)
    held_out = deploy.rollout_observations(policy, episodes=4, seed=30_000, sticks=BOTH)
    rows = []
    for terrain in ("flat", "rough"):
        episodes = [deploy.rollout_observations(policy, episodes=1, seed=seed + k,
                                                terrains=(terrain,), sticks=(stick,))
                    for k, stick in enumerate(BOTH)]
        calibration = np.concatenate([obs[: samples // 2] for obs in episodes])
        for name, (_, errors) in deploy.compare_variants(policy, calibration, held_out).items():
            within = all(errors[k] <= deploy.MAX_ERROR[k] for k in ("mean_abs_error",
                                                                    "max_abs_error"))
            rows.append((terrain, name, round(errors["mean_abs_error"], 4),
                         round(errors["max_abs_error"], 4), within))
    return rows


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("checkpoint", nargs="?", default=agent.SHIPPED_POLICY)
    parser.add_argument("--samples", type=int, default=1000, help="calibration observations")
    args = parser.parse_args()
    rows = run(args.checkpoint, args.samples)
    print(f"| calibrated on ({args.samples} obs) | variant | mean error | max error | within "
          f"deploy.MAX_ERROR |\n|---|---|---|---|---|")
    for row in rows:
        print("| " + " | ".join(str(v) for v in row) + " |")
