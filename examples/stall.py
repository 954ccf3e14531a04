"""Why a lap can stop at a corner: the stall at the projection angle's singularity, and a kick.

    python examples/stall.py --seed 1                       # the controller: where it stops
    python examples/stall.py policy --seed 1                # the shipped policy
    python examples/stall.py policy --laps 20 --kick 1      # seeds 0-19, with and without a kick
    python examples/stall.py runs/ship/checkpoint.pt --laps 20   # a checkpoint

At a corner the corners operator turns the command by 90 degrees. A shell rolling along an edge
has its motor axis w roughly across the edge, so the new command lies near the axis: the direction
the shell rolls worst (docs/concepts/projection_controller.md, the singularity). At the precise
stick, which steers as the projection controller does, the shell can come to rest there with the
pendulum on its projection angle: the angle error is about 0, the controller asks for nothing,
and, with the command near the axis, the pendulum's weight barely pulls towards it, so nothing
moves again (recipe.stall_gates names the state: a shell rolling slower than 1 rad/s whose
projection action is below 0.5). Measured in docs/RESULTS.md, "The stall at a corner".

run() follows one lap and prints the state where the robot stopped for good. --kick A wraps the
controller in a watchdog that asks for the action A (a swing of the pendulum) while the robot is
in that state, and laps() scores both over seeds 0 to N-1 with both operators at the stick (the
precise one by default, where the stall is). The watchdog is a probe, not a controller the
project ships: it shows what a policy must learn there (recipe.RecipeConfig.stall_kick
tries to teach it).
"""
import functools
import multiprocessing

import configs  # noqa: F401  first: it pins the CPU kernels before numpy and torch load
import numpy as np

import recipe
import rock
from examples import rectangle

STALL_GATE_RAD_S = 1.0
"""The rolling rate below which a shell whose controller asks for little counts as stalled."""
STALLED_S = 5.0
"""run() reports a stall the robot stayed in for at least this long."""


def make_controller(controller):
    """rectangle.make_controller's names and callables, or a checkpoint's path (*.pt)."""
    if isinstance(controller, str) and controller.endswith(".pt"):
        import agent
        return agent.load_policy(controller)
    return rectangle.make_controller(controller)


def stalled(obs, gate_rad_s=STALL_GATE_RAD_S) -> bool:
    """True where the shell rests at the singularity: recipe.stall_gates below 0.5."""
    obs = np.asarray(obs, dtype=np.float32).reshape(1, -1)
    return bool(recipe.stall_gates(obs, recipe.projection_actions(obs), gate_rad_s)[0] < 0.5)


class Watchdog:
    """controller, but while stalled(obs) the action kick; counts the steps it kicked."""

    def __init__(self, controller, kick):
        if not -1.0 <= kick <= 1.0:
            raise ValueError(f"kick={kick!r} must be an action in [-1, 1]")
        self.controller, self.kick, self.kicked = controller, kick, 0

    def reset(self):
        self.kicked = 0
        if hasattr(self.controller, "reset"):
            self.controller.reset()

    def __call__(self, obs):
        if stalled(obs):
            self.kicked += 1
            return np.array([self.kick], dtype=np.float32)
        return self.controller(obs)


class Recorder:
    """controller, keeping every observation and action it saw (run() reads the last stall)."""

    def __init__(self, controller):
        self.controller, self.steps = controller, []

    def __call__(self, obs):
        action = self.controller(obs)
        self.steps.append((np.asarray(obs), float(np.asarray(action).reshape(-1)[0])))
        return action


def run(controller="projection", seed=1, operator="corners", stick=rock.STICK_PRECISE) -> dict:
    """One lap; the lap's figures and, if it ended stalled for STALLED_S, that state: when and
    where it began, the rolling rate, the angle error, the action, the lean of the motor axis w
    from horizontal, and the angle between the command and w's ground projection (0 or 180 deg:
    along the axis, 90 deg: the rolling direction)."""
    recorder = Recorder(make_controller(controller))
    lap = rectangle.run(recorder, seed=seed, plot=False, operator=operator, stick=stick)
    flags = [stalled(obs) for obs, _ in recorder.steps]
    start = len(flags)
    while start > 0 and flags[start - 1]:
        start -= 1
    dt = rock.RockParams().control_period_s
    out = {"completed": lap["completed"], "time_s": lap["time_s"], "stall": None}
    if (len(flags) - start) * dt >= STALLED_S:
        obs, action = recorder.steps[start]
        col = rock.OBS_INDEX
        w, x, y, z = (obs[col[k]] for k in ("quat_w", "quat_x", "quat_y", "quat_z"))
        motor_axis = rock.rotation_matrix([x, y, z, w])[:, 2]              # w in the world (3,)
        axis = motor_axis[:2]                                             # on the ground (2,)
        command = obs[[col["command_x"], col["command_y"]]]
        cosine = axis @ command / (np.linalg.norm(axis) * np.linalg.norm(command))
        out["stall"] = {
            "from_s": round(start * dt, 2), "position_m": lap["path"][start].round(2).tolist(),
            "rolling_rad_s": round(float(obs[col["gyro_w_rad_s"]] / rock.OBS_SCALES[
                col["gyro_w_rad_s"]]), 3),
            "angle_error_deg": round(float(np.degrees(rock.projection_error(obs)[0])), 1),
            "action": round(action, 3),
            "motor_axis_lean_deg": round(float(np.degrees(np.arcsin(motor_axis[2]))), 1),
            "command_to_axis_deg": round(float(np.degrees(np.arccos(np.clip(cosine, -1, 1)))), 1)}
    return out


def one_lap(controller, kick, stick, operator, seed) -> tuple:
    base = make_controller(controller)
    lap = rectangle.run(base if kick is None else Watchdog(base, kick), seed=seed, plot=False,
                        operator=operator, stick=stick)
    return operator, seed, lap["completed"], lap["time_s"], lap["cross_track_rms_m"]


def laps(controller="projection", seeds=20, kick=1.0, stick=rock.STICK_PRECISE, jobs=2) -> list:
    """Rows (controller, kick, operator, laps, missed seeds, mean lap time, mean cross-track RMS)
    for seeds 0 to seeds - 1, without the watchdog (kick None) and with it."""
    rows = []
    for k in (None, kick):
        work = [(op, s) for op in ("tape", "corners") for s in range(seeds)]
        lap = functools.partial(one_lap, controller, k, stick)
        with multiprocessing.get_context("spawn").Pool(jobs) as pool:
            results = pool.starmap(lap, work)
        for op in ("tape", "corners"):
            mine = [r for r in results if r[0] == op]
            done = [r for r in mine if r[2]]
            rows.append((controller, "none" if k is None else f"{k:g}", op,
                         f"{len(done)}/{len(mine)}", [r[1] for r in mine if not r[2]],
                         round(float(np.mean([r[3] for r in done])), 1) if done else None,
                         round(float(np.mean([r[4] for r in mine])), 3)))
    return rows


if __name__ == "__main__":
    import examples
    parser = examples.cli(__doc__, outputs=False)
    parser.set_defaults(seed=1)
    parser.add_argument("controller", nargs="?", default="projection",
                        help="projection (default), policy, int8 or a checkpoint (*.pt)")
    parser.add_argument("--operator", default="corners", choices=["tape", "corners"])
    parser.add_argument("--stick", type=float, default=rock.STICK_PRECISE)
    parser.add_argument("--laps", type=int, default=0,
                        help="score seeds 0 to N-1 with and without the kick (default: one lap)")
    parser.add_argument("--kick", type=float, default=1.0, help="the watchdog's action, -1 to 1")
    parser.add_argument("--jobs", type=int, default=2, help="processes (one per core)")
    args = parser.parse_args()
    if args.controller not in ("projection", "policy", "int8") and not (
            args.controller.endswith(".pt")):
        parser.error(f"controller {args.controller!r}: projection, policy, int8 or a *.pt file")
    if not -1.0 <= args.kick <= 1.0:
        parser.error(f"--kick {args.kick}: must be an action in [-1, 1]")
    if args.laps:
        print("| controller | kick | operator | laps | missed seeds | lap time (s) | cross-track "
              "RMS (m) |\n|---|---|---|---|---|---|---|")
        for row in laps(args.controller, args.laps, args.kick, args.stick, args.jobs):
            print("| " + " | ".join(str(v) for v in row) + " |")
    else:
        print(run(args.controller, args.seed, args.operator, args.stick))
