"""Why a lap can stop at a corner: a stall of the projection controller's steering, and a kick.

    python examples/stall.py --seed 1                       # the controller: where it stops
    python examples/stall.py policy --seed 1                # the shipped policy
    python examples/stall.py policy --laps 20 --kick 1      # seeds 0-19, with and without a kick
    python examples/stall.py CHECKPOINT --laps 20           # a run's (recipe.py --run-dir)

At a corner the corners operator turns the command by 90 degrees. A shell rolling along an edge
has its motor axis w roughly across the edge, so the new command lies near the axis, the direction
a shell cannot roll in without turning first (docs/concepts/projection_controller.md). At the
precise stick, which steers as the projection controller does, the shell can come to rest there
with the pendulum on its projection angle: the angle error small, the controller asking
for almost nothing, and nothing moving again for the rest of the lap (stalled() names the state:
a shell rolling slower than 0.5 rad/s whose projection action is below 0.25). Measured in
docs/RESULTS.md, "The stall".

run() follows one lap and prints the state the robot stopped in for good. With --laps, --kick A
wraps the controller in a watchdog that asks for the action A (a swing of the pendulum) while the
robot is in that state, and laps() scores both over seeds 0 to N-1 with both operators at the
stick (the precise one by default, where the stall is). The watchdog is a probe, not a
controller the project ships: it shows what a policy must learn there.
"""
import functools
import multiprocessing

if __name__ == "__main__":  # a run starts here: pin the CPU kernels before numpy and torch load
    import cpu; cpu.pin()  # noqa: E702
import numpy as np

import examples
import recipe
import robot
import rock
from examples import rectangle

STALL_GATE_RAD_S = 1.0
"""Twice the rolling rate below which a shell counts as at rest (0.5 rad/s)."""
STALL_ACTION = 0.5
"""Twice the projection action below which the controller asks for almost nothing (0.25)."""
GYRO_W = robot.OBS_INDEX["gyro_w_rad_s"]
STALLED_S = 5.0
"""run() reports a stall the robot stayed in for at least this long."""


def make_controller(controller):
    """rectangle.make_controller's names and callables, or a checkpoint's path (*.pt)."""
    if isinstance(controller, str) and controller.endswith(".pt"):
        import agent
        return agent.load_policy(controller)
    return rectangle.make_controller(controller)


def stalled_steps(obs, gate_rad_s=STALL_GATE_RAD_S) -> np.ndarray:
    """(B,) True where a batch (B, 45) is stalled: rolling slower than gate_rad_s / 2 while the
    projection controller asks for less than STALL_ACTION / 2."""
    obs = np.asarray(obs, dtype=np.float32)
    rolling = np.abs(obs[:, GYRO_W] / robot.OBS_SCALES[GYRO_W]) / gate_rad_s              # (B,)
    asked = np.abs(recipe.teacher_actions(obs).reshape(-1)) / STALL_ACTION                 # (B,)
    return np.clip(np.maximum(rolling, asked), 0.0, 1.0).astype(np.float32) < 0.5


def stalled(obs, gate_rad_s=STALL_GATE_RAD_S) -> bool:
    """stalled_steps for one observation (45,)."""
    return bool(stalled_steps(np.reshape(obs, (1, -1)), gate_rad_s)[0])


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

    def reset(self):
        self.steps = []
        if hasattr(self.controller, "reset"):
            self.controller.reset()

    def __call__(self, obs):
        action = self.controller(obs)
        self.steps.append((np.asarray(obs), float(np.asarray(action).reshape(-1)[0])))
        return action


def stall_state(obs) -> dict:
    """What the observation says of a stalled robot: its rolling rate, the angle error, the lean
    of the motor axis w from horizontal, and the angle between the command and the line of w on
    the ground (0: along the axis, 90: the rolling direction)."""
    col = robot.OBS_INDEX
    w, x, y, z = (obs[col[k]] for k in ("quat_w", "quat_x", "quat_y", "quat_z"))
    motor_axis = robot.rotation_matrix([x, y, z, w])[:, 2]                # w in the world (3,)
    command = obs[[col["command_x"], col["command_y"]]]
    ground = max(float(np.linalg.norm(motor_axis[:2])), 1e-9)             # 0: the axis vertical
    cosine = abs(motor_axis[:2] @ command) / (ground * float(np.linalg.norm(command)))
    return {"rolling_rad_s": round(float(obs[col["gyro_w_rad_s"]]
                                         / robot.OBS_SCALES[col["gyro_w_rad_s"]]), 3),
            "angle_error_deg": round(float(np.degrees(robot.projection_error(obs)[0])), 1),
            "motor_axis_lean_deg": round(float(np.degrees(np.arcsin(motor_axis[2]))), 1),
            "command_to_axis_deg": round(float(np.degrees(np.arccos(min(cosine, 1.0)))), 1)}


def run(controller="projection", seed=1, operator="corners", stick=robot.STICK_PRECISE) -> dict:
    """One lap; its figures and, if it ended in the stalled state (stalled) for at least
    STALLED_S, the stall: from when, where (and how far from the nearest corner), and the last
    step's state (stall_state) with the action the controller gave it."""
    recorder = Recorder(make_controller(controller))
    lap = rectangle.run(recorder, seed=seed, plot=False, operator=operator, stick=stick)
    flags = stalled_steps(np.stack([obs for obs, _ in recorder.steps]))                # (T,)
    start = len(flags)
    while start > 0 and flags[start - 1]:
        start -= 1
    dt = robot.RockParams().control_period_s
    out = {"completed": lap["completed"], "time_s": lap["time_s"], "stall": None}
    if (len(flags) - start) * dt >= STALLED_S:
        obs, action = recorder.steps[-1]
        where = lap["path"][-1]
        corner = float(np.min(np.linalg.norm(rectangle.CORNERS - where, axis=1)))
        out["stall"] = {"from_s": round(start * dt, 2), "position_m": where.round(2).tolist(),
                        "corner_m": round(corner, 2), **stall_state(obs),
                        "action": round(action, 3)}
    return out


def one_lap(controller, kick, stick, operator, seed) -> tuple:
    base = make_controller(controller)
    lap = rectangle.run(base if kick is None else Watchdog(base, kick), seed=seed, plot=False,
                        operator=operator, stick=stick)
    return operator, seed, lap["completed"], lap["time_s"], lap["cross_track_rms_m"]


def laps(controller="projection", seeds=20, kick=1.0, stick=robot.STICK_PRECISE, jobs=2) -> list:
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
    parser = examples.cli(__doc__, outputs=False)
    parser.set_defaults(seed=1)
    parser.add_argument("controller", nargs="?", default="projection",
                        help="projection (default), policy, int8 or a checkpoint (*.pt)")
    parser.add_argument("--operator", default="corners", choices=["tape", "corners"])
    parser.add_argument("--stick", type=examples.stick_arg, default=robot.STICK_PRECISE)
    parser.add_argument("--laps", type=int, default=0,
                        help="score seeds 0 to N-1 with and without the kick (default: one lap "
                        "of --seed with --operator)")
    parser.add_argument("--kick", type=float, default=1.0,
                        help="with --laps: the watchdog's action, -1 to 1 (default 1)")
    parser.add_argument("--jobs", type=int, default=2, help="processes (one per core)")
    args = parser.parse_args()
    if args.controller not in ("projection", "policy", "int8") and not (
            args.controller.endswith(".pt")):
        parser.error(f"controller {args.controller!r}: projection, policy, int8 or a *.pt file")
    if not -1.0 <= args.kick <= 1.0:
        parser.error(f"--kick {args.kick}: must be an action in [-1, 1]")
    if args.laps < 0 or args.jobs < 1:
        parser.error(f"--laps {args.laps} must be >= 0 and --jobs {args.jobs} >= 1")
    if args.laps:
        print("| controller | kick | operator | laps | missed seeds | lap time (s) | cross-track "
              "RMS (m) |\n|---|---|---|---|---|---|---|")
        for row in laps(args.controller, args.laps, args.kick, args.stick, args.jobs):
            print("| " + " | ".join(str(v) for v in row) + " |")
    else:
        print(run(args.controller, args.seed, args.operator, args.stick))
