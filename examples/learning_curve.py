"""The learning curve of a training run, from its log.csv: return and velocity along the command,
and PPO's health beside them: the KL of each update, its clip fraction and the critic's explained
variance (a healthy run keeps the KL near its target, the clip fraction at 0.05-0.3 and the
explained variance well above 0).

    python examples/learning_curve.py runs/ppo/log.csv            # writes runs/learning_curve/*.png
    python examples/learning_curve.py runs/ppo/log.csv --baseline 0.16
    python examples/learning_curve.py runs/ppo/log.csv --window 200000,300000   # and one line

--baseline draws a speed to beat as a line (for example the projection controller's v.d from
python examples/compare.py; training rollouts are not the held-out score, so read it as a guide).
"""
import csv
import math
import os

if __name__ == "__main__":  # a run starts here: pin the CPU kernels before numpy and torch load
    import cpu; cpu.pin()  # noqa: E702
import numpy as np

import examples


def read_log(path) -> dict:
    """The log's columns as lists of floats (mean_return is nan until an episode has finished)."""
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    if not rows:
        raise ValueError(f"{path} has no iterations yet")
    return {key: [float(row[key]) for row in rows] for key in rows[0]}


def summary(log: dict, start=0, end=math.inf) -> dict:
    """The iterations whose step count is in [start, end]: their mean rollout v.d and the medians
    of the KL, the clip fraction, the explained variance, the learning rate and the action std
    (one figure each to compare runs by; a run replays its first steps whatever its total_steps,
    so a long run's log can be read over a short one's window)."""
    rows = [i for i, s in enumerate(log["steps"]) if start <= s <= end]
    if not rows:
        raise ValueError(f"no iteration of the log lies in steps [{start}, {end}] (the log runs "
                         f"from {log['steps'][0]:.0f} to {log['steps'][-1]:.0f})")
    pick = {key: np.array(log[key])[rows] for key in log}
    return {"iterations": len(rows), "v.d m/s": round(float(pick["velocity_along_m_s"].mean()), 4),
            **{key: float(f"{np.median(pick[key]):.4g}") for key in
               ("kl", "clip_fraction", "explained_variance", "lr", "std") if key in pick}}


def run(log_csv, baseline_m_s=None, out_dir=None) -> dict:
    """Plots the run; returns the columns, the figure and its path."""
    import matplotlib.pyplot as plt
    log = read_log(log_csv)
    steps = [s / 1e6 for s in log["steps"]]
    health = all(key in log for key in ("kl", "clip_fraction", "explained_variance"))
    fig, axes = plt.subplots(2 if health else 1, 2, figsize=(10, 7 if health else 3.5),
                             squeeze=False)
    (ax1, ax2) = axes[0]
    finished = [(s, r) for s, r in zip(steps, log["mean_return"]) if not math.isnan(r)]
    ax1.plot([s for s, _ in finished], [r for _, r in finished])
    ax1.set_xlabel("environment steps (millions)")
    ax1.set_ylabel("mean return of the last 50 episodes")
    along = np.array(log["velocity_along_m_s"])
    window = min(20, len(along))                      # the trend under the rollout-to-rollout noise

    def trend(ax, values, color, label):
        ax.plot(steps, values, color=color, alpha=0.3, lw=0.8)
        smooth = np.convolve(values, np.ones(window) / window, mode="valid")
        ax.plot(steps[window - 1:], smooth, color=color, lw=2, label=label)

    trend(ax2, along, "tab:blue", f"training rollouts, mean of {window} iterations")
    if baseline_m_s is not None:
        ax2.axhline(baseline_m_s, color="grey", ls="--", label=f"baseline {baseline_m_s:.3f} m/s")
    ax2.set_xlabel("environment steps (millions)")
    ax2.set_ylabel("velocity along the command (m/s)")
    ax2.legend(fontsize=8)
    if health:
        ax3, ax4 = axes[1]
        trend(ax3, np.array(log["kl"]), "tab:red", "KL of the update (mean of minibatches)")
        trend(ax3, np.array(log["clip_fraction"]) / 10, "tab:green", "clip fraction / 10")
        ax3.set_xlabel("environment steps (millions)")
        ax3.set_ylabel("KL; clip fraction / 10")
        ax3.legend(fontsize=8)
        trend(ax4, np.array(log["explained_variance"]), "tab:purple",
              f"explained variance, mean of {window} iterations")
        ax4.axhline(0.0, color="grey", ls=":", lw=0.8)
        ax4.set_ylim(-0.5, 1.05)
        ax4.set_xlabel("environment steps (millions)")
        ax4.set_ylabel("the critic's explained variance")
        ax4.legend(fontsize=8)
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
    parser.add_argument("--window", default="", help="START,END steps: print the run's mean v.d "
                        "and median KL, clip fraction, explained variance, lr and std there")
    args = parser.parse_args()
    if args.window:
        try:
            start, end = (float(x) for x in args.window.split(","))
        except ValueError:
            parser.error(f"--window {args.window!r} must be START,END in steps, like 200000,300000")
        print(summary(read_log(args.log_csv), start, end))
    examples.script_backend()
    print(run(args.log_csv, args.baseline, examples.DOCS if args.docs else args.out_dir)["plot"])
