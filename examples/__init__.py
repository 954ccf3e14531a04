"""Example scripts. Each has run(...) that returns its data (numbers, time series, paths and the
matplotlib figure) for a notebook, and a command line: python examples/NAME.py --help.

Output goes under runs/NAME/ unless out_dir says otherwise; --docs regenerates the figure that
docs/ holds for the README.
"""
import argparse
import os

import robot

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
DOCS = os.path.join(REPO, "docs")


def output_dir(out_dir, name) -> str:
    """out_dir, or runs/NAME under the working directory; created."""
    path = out_dir or os.path.join("runs", name)
    os.makedirs(path, exist_ok=True)
    return path


def save(fig, out_dir, name, filename) -> str:
    """Saves fig as out_dir/filename (out_dir: see output_dir) and returns the path."""
    path = os.path.join(output_dir(out_dir, name), filename)
    fig.savefig(path, dpi=100, bbox_inches="tight")
    return path


def cli(doc, seed=True, outputs=True) -> argparse.ArgumentParser:
    """A parser with the script's docstring as help, --seed (seed=True), --out-dir and --docs
    (outputs=True)."""
    parser = argparse.ArgumentParser(description=doc,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    if seed:
        parser.add_argument(
            "--seed", type=int, default=0, help="seed of the robot's start (default %(default)s)"
        )
    if outputs:
        parser.add_argument("--out-dir", default=None, help="where figures go (default runs/NAME)")
        parser.add_argument(
            "--docs", action="store_true", help="write the figure into docs/ (the README's)"
        )
    return parser


def script_backend():
    """Scripts save files and need no window: the non-interactive backend (never in run())."""
    import matplotlib
    matplotlib.use("Agg")


def check_stick(stick, name="stick") -> float:
    """stick (the deflection an example drives at) if it is in [STICK_PRECISE, STICK_FULL], else
    ValueError naming it and the range: the one stick check of the examples."""
    if not (isinstance(stick, (int, float)) and robot.STICK_PRECISE <= stick <= robot.STICK_FULL):
        raise ValueError(f"{name}={stick!r} must be in [{robot.STICK_PRECISE}, "
                         f"{robot.STICK_FULL}] (the precise gait to full stick)")
    return float(stick)


def stick_arg(text) -> float:
    """argparse's type for --stick: a number checked by check_stick."""
    try:
        return check_stick(float(text))
    except ValueError as error:
        raise argparse.ArgumentTypeError(str(error).replace("stick=", "")) from None


def recovery_flag(parser):
    """--no-recovery: drive without robot.StallRecovery (on by default in closed loop)."""
    parser.add_argument("--no-recovery", dest="recovery", action="store_false",
                        help="drive without stall recovery (robot.StallRecovery; default on)")
