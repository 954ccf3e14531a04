"""The learning curve of a training run, from its log.csv: return and velocity along the command.

    python examples/learning_curve.py runs/ppo/log.csv            # writes runs/learning_curve/*.png
    python examples/learning_curve.py runs/ppo/log.csv --baseline 0.16

--baseline draws a speed to beat as a line (for example the projection controller's v.d from
python examples/compare.py; training rollouts are not the held-out score, so read it as a guide).
"""
import csv
import math
import os

import configs  # noqa: F401  first: it pins the CPU kernels before numpy and torch load
import numpy as np

import examples


def read_log(path) -> dict:
    """The log's columns as lists of floats (mean_return is nan until an episode has finished)."""
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    if not rows:
        raise ValueError(f"{path} has no iterations yet")
    return {key: [float(row[key]) for row in rows] for key in rows[0]}


def run(log_csv, baseline_m_s=None, out_dir=None) -> dict:
    """Plots the run; returns the columns, the figure and its path."""
    import matplotlib.pyplot as plt
    log = read_log(log_csv)
    steps = [s / 1e6 for s in log["steps"]]
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 3.5))
    finished = [(s, r) for s, r in zip(steps, log["mean_return"]) if not math.isnan(r)]
    ax1.plot([s for s, _ in finished], [r for _, r in finished])
    ax1.set_xlabel("environment steps (millions)")
    ax1.set_ylabel("mean return of the last 50 episodes")
    along = np.array(log["velocity_along_m_s"])
    ax2.plot(steps, along, color="tab:blue", alpha=0.3, lw=0.8, label="training rollouts")
    window = min(20, len(along))                      # the trend under the rollout-to-rollout noise
    smooth = np.convolve(along, np.ones(window) / window, mode="valid")
    ax2.plot(steps[window - 1:], smooth, color="tab:blue", lw=2,
             label=f"mean of {window} iterations")
    if baseline_m_s is not None:
        ax2.axhline(baseline_m_s, color="grey", ls="--", label=f"baseline {baseline_m_s:.3f} m/s")
    ax2.set_xlabel("environment steps (millions)")
    ax2.set_ylabel("velocity along the command (m/s)")
    ax2.legend(fontsize=8)
    name = os.path.splitext(os.path.basename(log_csv))[0]            # a run's log.csv: its run
    if name == "log":
        name = os.path.basename(os.path.dirname(os.path.abspath(log_csv)))
    fig.suptitle(f"learning curve of {name}: {len(steps)} iterations, {steps[-1]:.2f} M steps, "
                 f"{log['elapsed_s'][-1] / 60:.1f} min")
    fig.tight_layout()
    filename = "learning_curve.png" if out_dir == examples.DOCS else f"learning_curve_{name}.png"
    path = examples.save(fig, out_dir, "learning_curve", filename)
    return {"log": log, "figure": fig, "plot": path}


if __name__ == "__main__":
    parser = examples.cli(__doc__, seed=False)
    parser.add_argument("log_csv", help="a run's log.csv")
    parser.add_argument("--baseline", type=float, default=None, help="a speed to draw, m/s")
    args = parser.parse_args()
    examples.script_backend()
    print(run(args.log_csv, args.baseline, examples.DOCS if args.docs else args.out_dir)["plot"])
