"""Why a lap can stop at a corner, and the stall recovery that gets it going again.

    python examples/stall.py --seed 1                          # the controller, recovery off
    python examples/stall.py policy --seed 1                   # the shipped policy
    python examples/stall.py policy --laps 40                  # seeds 0-39, without and with it
    python examples/stall.py --laps 40 --first-seed 40         # seeds 40-79
    python examples/stall.py teacher:0.25 --laps 40 --first-seed 40   # what the recipe imitates
    python examples/stall.py --docs                            # docs/stall_recovery.png

At a corner the corners operator turns the command by 90 degrees. A shell rolling along an edge
has its motor axis w roughly across the edge, so the new command lies near the axis, the direction
a shell cannot roll in without turning first (docs/concepts/projection_controller.md). At the
precise stick, which steers as the projection controller does, the shell can come to rest there
with the pendulum on its projection angle: the angle error small, the controller asking
for almost nothing, and nothing moving again for the rest of the lap. stalled() names the state
by robot.StallRecovery's own thresholds (rolling slower than rest_rad_s, the angle error below
error_rad). Measured in docs/RESULTS.md, "The stall".

run() follows one lap without stall recovery (the demonstration: where the robot stops for good
and in which pose); --recovery runs it with. With --laps, laps() scores seeds first_seed to
first_seed + N - 1 with both operators at the stick (the precise one by default, where the stall
is), without robot.StallRecovery and with it, and counts its kicks.
"""
import contextlib
import functools
import io
import multiprocessing

if __name__ == "__main__":  # a run starts here: pin the CPU kernels before numpy and torch load
    import cpu; cpu.pin()  # noqa: E702
import numpy as np

import examples
import robot
from examples import rectangle

STALLED_S = 5.0
"""run() reports a stall the robot stayed in for at least this long."""


class Teacher:
    """The recipe's teacher as a controller: the projection law with its jump at an error of +-pi
    made a ramp ramp_rad wide (recipe.teacher_actions), what the recipe's actor imitates."""

    def __init__(self, ramp_rad: float):
        import recipe                                        # torch: only where a teacher drives
        recipe.RecipeConfig(teacher_ramp_rad=ramp_rad)       # the recipe's range check
        self.ramp_rad, self.actions = ramp_rad, recipe.teacher_actions

    def __call__(self, obs):
        return self.actions(np.asarray(obs, np.float32)[None], self.ramp_rad)[0]


def make_controller(controller):
    """rectangle.make_controller's names and callables, a checkpoint's path (*.pt), or teacher:RAD
    (the recipe's teacher with a ramp RAD wide: Teacher)."""
    if isinstance(controller, str) and controller.endswith(".pt"):
        import agent
        return agent.load_policy(controller)
    if isinstance(controller, str) and controller.startswith("teacher:"):
        try:
            ramp_rad = float(controller.split(":", 1)[1])
        except ValueError:
            raise ValueError(f"controller={controller!r}: teacher:RAD takes a ramp width in "
                             "radians, e.g. teacher:0.25") from None
        return Teacher(ramp_rad)
    return rectangle.make_controller(controller)


def stalled_steps(obs, recovery=None) -> np.ndarray:
    """(B,) True where a batch (B, 45) is stalled by recovery's thresholds (default: the shipped
    robot.StallRecovery's): rolling slower than rest_rad_s, the angle error below error_rad."""
    return (recovery or robot.StallRecovery(None)).stalled(np.asarray(obs, dtype=float))


def stalled(obs) -> bool:
    """stalled_steps for one observation (45,)."""
    return bool(stalled_steps(obs)[0])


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


def run(controller="projection", seed=1, operator="corners", stick=robot.STICK_PRECISE,
        recovery=False) -> dict:
    """One lap (without stall recovery unless recovery); its figures and, if it ended in the
    stalled state (stalled) for at least STALLED_S, the stall: from when, where (and how far from
    the nearest corner), and the last step's state (stall_state) with the action it was given."""
    recorder = Recorder(make_controller(controller))
    with contextlib.redirect_stdout(io.StringIO()):               # rectangle.run's own line
        lap = rectangle.run(recorder, seed=seed, plot=False, operator=operator, stick=stick,
                            recovery=recovery)
    flags = stalled_steps(np.stack([obs for obs, _ in recorder.steps]))                # (T,)
    start = len(flags)
    while start > 0 and flags[start - 1]:
        start -= 1
    dt = robot.RockParams().control_period_s
    out = {"completed": lap["completed"], "time_s": lap["time_s"], "stall": None,
           "stall_kicks": lap["stall_kicks"]}
    if (len(flags) - start) * dt >= STALLED_S:
        obs, action = recorder.steps[-1]
        where = lap["path"][-1]
        corner = float(np.min(np.linalg.norm(rectangle.CORNERS - where, axis=1)))
        out["stall"] = {"from_s": round(start * dt, 2), "position_m": where.round(2).tolist(),
                        "corner_m": round(corner, 2), **stall_state(obs),
                        "action": round(action, 3)}
    return out


def passing_stalls(flags) -> list:
    """Lengths (steps) of the runs of stalled steps that ended before the lap did: the robot
    passing through the stalled state on its way round, as opposed to stopping there."""
    runs, length = [], 0
    for flag in flags:
        if flag:
            length += 1
        elif length:
            runs, length = runs + [length], 0
    return runs


def one_lap(stick, settings, controller, recovery, operator, seed) -> tuple:
    recorder = Recorder(make_controller(controller))
    wrapped = robot.StallRecovery(recorder, **settings) if recovery else recorder
    with contextlib.redirect_stdout(io.StringIO()):               # a row of the table instead
        lap = rectangle.run(wrapped, seed=seed, plot=False, operator=operator, stick=stick,
                            recovery=False)                 # wrapped here, with these settings
    passing = passing_stalls(stalled_steps(np.stack([obs for obs, _ in recorder.steps])))
    return (controller, recovery, operator, seed), (lap["completed"], lap["time_s"],
                                                   lap["cross_track_rms_m"],
                                                   wrapped.fired if recovery else 0, passing)


def ratios(laps, one, other) -> tuple:
    """Mean lap time and cross-track RMS of laps[one] over laps[other] ({seed: (completed, time,
    cross-track, kicks)}), on the seeds where both complete, and how many those are."""
    both = [s for s in laps[one] if laps[one][s][0] and laps[other][s][0]]
    if not both:
        return float("nan"), float("nan"), 0
    mean = {key: np.mean([[laps[key][s][1], laps[key][s][2]] for s in both], axis=0)
            for key in (one, other)}
    time, track = mean[one] / mean[other]
    return round(float(time), 3), round(float(track), 3), len(both)


def laps(controllers=("policy", "projection"), seeds=40, first_seed=0, stick=robot.STICK_PRECISE,
         jobs=2, settings=None) -> list:
    """Markdown rows: each controller with stall recovery (robot.StallRecovery(**settings)) and
    without, both operators, seeds first_seed to first_seed + seeds - 1: laps, missed seeds,
    kicks, the longest pass through the stalled state (s) and how many, mean lap time and
    cross-track RMS, and both as ratios to the projection controller without recovery (the
    stricter baseline) on the seeds where both complete; int8 also against the float policy."""
    work = [(c, on, op, s) for c in controllers for on in (False, True)
            for op in ("tape", "corners") for s in range(first_seed, first_seed + seeds)]
    with multiprocessing.get_context("spawn").Pool(jobs) as pool:
        results = dict(pool.starmap(functools.partial(one_lap, stick, settings or {}), work))
    table = {}
    for (c, on, op, s), lap in results.items():
        table.setdefault((c, on, op), {})[s] = lap
    rows = []
    for (c, on, op), mine in table.items():
        done = [lap for lap in mine.values() if lap[0]]
        time = round(float(np.mean([lap[1] for lap in done])), 1) if done else None
        track = round(float(np.mean([lap[2] for lap in mine.values()])), 3)
        versus = [("projection, off", ("projection", False, op))]
        if c == "int8" and ("policy", True, op) in table:
            versus.append(("policy, on", ("policy", True, op)))
        against = "; ".join(f"{name}: {ratios(table, (c, on, op), key)}" for name, key in versus
                            if key in table)
        passing = [n for lap in mine.values() for n in lap[4]]
        dt = robot.RockParams().control_period_s
        rows.append(f"| {c} | {'on' if on else 'off'} | {op} | {len(done)}/{len(mine)} | "
                    f"{[s for s, lap in mine.items() if not lap[0]]} | "
                    f"{sum(lap[3] for lap in mine.values())} | "
                    f"{max(passing, default=0) * dt:.2f} s of {len(passing)} | {time} | {track} | "
                    f"{against} |")
    return rows


def figure(controller="projection", seed=1, operator="corners", stick=robot.STICK_PRECISE,
           out_dir=None) -> dict:
    """One lap without stall recovery and the same with it (one lap each, as this CPU runs it):
    the paths, and the rolling rate, the angle error and the action about the first kick."""
    import matplotlib.pyplot as plt
    laps = {}
    for on in (False, True):
        recovery = robot.StallRecovery(make_controller(controller))
        recorder = Recorder(recovery if on else recovery.controller)
        kicks = []
        lap = rectangle.run(recorder, seed=seed, plot=False, operator=operator, stick=stick,
                            recovery=False, on_step=lambda env: kicks.append(recovery.fired))
        laps[on] = (lap, recorder.steps, np.diff(kicks, prepend=0) > 0)
    fig, (top, series) = plt.subplots(1, 2, figsize=(11, 4), gridspec_kw={"width_ratios": [1, 1.4]})
    closed = np.vstack([rectangle.CORNERS, rectangle.CORNERS[:1]])
    top.plot(closed[:, 0], closed[:, 1], color="tab:blue", lw=6, alpha=0.3, label="tape")
    for on, color, style in ((True, "goldenrod", "-"), (False, "tab:red", "--")):
        lap, _, kicked = laps[on]
        label = f"recovery {'on' if on else 'off'}: " + (f"lap in {lap['time_s']:.1f} s" if
                                                         lap["completed"] else "no lap")
        top.plot(*lap["path"].T, color=color, ls=style, lw=1.2, label=label)
        if on:
            top.plot(*lap["path"][1:][kicked].T, "k^", ms=7, label="kick")
        elif not lap["completed"]:
            top.plot(*lap["path"][-1], "x", color=color, ms=10, mew=2, label="at rest from here")
    top.set_aspect("equal")
    top.set_xlabel("x (m)")
    top.set_ylabel("y (m)")
    top.legend(loc="center", fontsize=8)
    _, steps, kicked = laps[True]
    obs = np.stack([o for o, _ in steps])
    t = np.arange(len(obs)) * robot.RockParams().control_period_s
    first = int(np.argmax(kicked)) if kicked.any() else len(obs) // 2
    window = slice(max(0, first - 250), min(len(obs), first + 150))
    gyro = robot.OBS_INDEX["gyro_w_rad_s"]
    series.plot(t[window], np.abs(obs[window, gyro] / robot.OBS_SCALES[gyro]), label="|rolling| "
                "(rad/s)")
    series.plot(t[window], np.abs(robot.projection_error(obs[window])), label="|angle error| (rad)")
    series.plot(t[window], [a for _, a in steps[window]], label="action")
    series.axhline(recovery.rest_rad_s, color="grey", ls=":", lw=1)
    series.axvspan(t[first] - recovery.hold_s, t[first], color="grey", alpha=0.15,
                   label=f"stalled for hold_s = {recovery.hold_s} s")
    series.axvspan(t[first], t[first] + recovery.kick_s, color="goldenrod", alpha=0.3,
                   label=f"kick {recovery.kick:g} for kick_s = {recovery.kick_s} s")
    series.set_title("recovery on, about its first kick (dotted: rest_rad_s)", fontsize=9)
    series.set_xlabel("time (s)")
    series.set_ylim(-1.1, 3.0)
    series.legend(fontsize=8, loc="upper left")
    fig.suptitle(f"{controller}, {operator} operator, seed {seed}, stick {stick:g}: the stall and "
                 "its escape (one lap each)")
    return {"laps": {on: lap for on, (lap, _, _) in laps.items()}, "figure": fig,
            "plot": examples.save(fig, out_dir, "stall", "stall_recovery.png")}


if __name__ == "__main__":
    parser = examples.cli(__doc__)
    parser.set_defaults(seed=1)
    parser.add_argument("controller", nargs="?", default=None,
                        help="projection (default), policy, int8, a checkpoint (*.pt) or "
                        "teacher:RAD (the recipe's teacher, its ramp RAD wide); with --laps, "
                        "comma-separated (default policy,projection)")
    parser.add_argument("--operator", default="corners", choices=["tape", "corners"])
    parser.add_argument("--stick", type=examples.stick_arg, default=robot.STICK_PRECISE)
    parser.add_argument("--recovery", action="store_true",
                        help="the one lap with stall recovery (default off: the stall shows)")
    parser.add_argument("--laps", type=int, default=0,
                        help="score N seeds with and without recovery (default: one lap of "
                        "--seed with --operator)")
    parser.add_argument("--first-seed", type=int, default=0, help="with --laps: the first seed")
    for name, text in (("hold_s", "how long stalled before a kick"), ("kick_s", "its length"),
                       ("kick", "its action, -1 to 1")):
        parser.add_argument(f"--{name.replace('_', '-')}", type=float, default=None,
                            help=f"with --laps: StallRecovery.{name}, {text} (default "
                            f"{getattr(robot.StallRecovery(None), name)})")
    parser.add_argument("--jobs", type=int, default=2, help="processes (one per core)")
    args = parser.parse_args()
    names = (args.controller or ("policy,projection" if args.laps else "projection")).split(",")
    for name in names:
        if name.startswith("teacher:"):
            try:
                make_controller(name)
            except ValueError as error:
                parser.error(str(error))
        elif name not in ("projection", "policy", "int8") and not name.endswith(".pt"):
            parser.error(f"controller {name!r}: projection, policy, int8, a *.pt file or "
                         "teacher:RAD")
    if args.laps < 0 or args.jobs < 1:
        parser.error(f"--laps {args.laps} must be >= 0 and --jobs {args.jobs} >= 1")
    if args.docs or args.out_dir:
        examples.script_backend()
        print(figure(names[0], args.seed, args.operator, args.stick,
                     examples.DOCS if args.docs else args.out_dir)["plot"])
    elif args.laps:
        settings = {k: getattr(args, k) for k in ("hold_s", "kick_s", "kick")
                    if getattr(args, k) is not None}
        try:
            robot.StallRecovery(None, **settings)                # checked before any lap
        except ValueError as error:
            parser.error(str(error))
        print(f"seeds {args.first_seed}-{args.first_seed + args.laps - 1}, stick {args.stick}, "
              f"recovery {settings or 'as shipped'}\n| controller | recovery | operator | laps | "
              "missed seeds | kicks | longest pass through the stall | lap time (s) | "
              "cross-track RMS (m) | lap time, cross-track ratios (seeds both complete) |\n"
              "|---|---|---|---|---|---|---|---|---|---|")
        print("\n".join(laps(names, args.laps, args.first_seed, args.stick, args.jobs, settings)))
    else:
        print(run(names[0], args.seed, args.operator, args.stick, args.recovery))
