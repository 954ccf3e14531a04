"""The firmware in the loop: rock.ino itself, compiled on the host (firmware/sitl/), drives the
simulated robot round the 2 m x 3 m rectangle, the tape operator at the station sending real command
packets over the simulated radio; beside it the same lap in Python (examples/rectangle.py: the
projection controller, or the int8 model in the host's TFLite Micro) with the firmware's delay
(robot.RockParams firmware_loop, action_delay_s by firmware.firmware_delay_s and the latency).

    python examples/firmware_loop.py                          # both modes, seeds 0 1 2
    python examples/firmware_loop.py --modes policy --seeds 0 1 2 3 4 5 6 7 8 9
    python examples/firmware_loop.py --modes policy --stick 1        # at full stick
    python examples/firmware_loop.py --latency-us 1000               # the module answers 1 ms late

In policy mode the weights are read from flash (firmware/README.md, "Where the model lives"):
the budget's 6.5 ms of inference (firmware.FIRMWARE_BUDGET_US) puts the voltage about 10 ms into the
12 ms step.
"""
import contextlib
import io

if __name__ == "__main__":  # a run starts here: pin the CPU kernels before numpy and torch load
    import cpu; cpu.pin()  # noqa: E702
import numpy as np

import examples
import firmware
import robot
import rock
from firmware import sitl
from examples import rectangle

MODES = {"projection": (sitl.PROJECTION, "projection"), "policy": (sitl.POLICY, "int8")}
"""Station mode and the Python controller whose lap stands beside the firmware's."""


def tape_operator(mode, stick=robot.STICK_PRECISE):
    """The person at the station (rectangle.py's tape operator): the stick at deflection stick
    towards the tape point LOOKAHEAD_M beyond the robot's progress, which never decreases."""
    state = {"progress": 0.0, "completed": False}

    def operator(position, t_s):
        state["progress"] = rectangle.tape_progress(position, state["progress"])
        state["completed"] = bool(state["progress"] >= rectangle.PERIMETER_M -
                                  rectangle.SWITCH_RADIUS_M)
        aim = rectangle.tape_point(state["progress"] + rectangle.LOOKAHEAD_M)
        return mode, robot.stick(aim - position, stick)
    return operator, state


def run(mode="projection", seed=0, time_limit_s=120.0, plot=False, out_dir=None,
        stick=robot.STICK_PRECISE, recovery=True, latency_us=0) -> dict:
    """One lap with the compiled firmware (recovery False: built with ROCK_RECOVERY 0), the
    operator's stick at deflection stick, the motor module answering latency_us late. Returns
    rectangle.lap_figures of its path (sampled every control step from the release), the
    telemetry's longest step times, and the serial text."""
    if mode not in MODES:
        raise ValueError(f"mode={mode!r} must be one of {sorted(MODES)}")
    examples.check_stick(stick)
    if not 0 <= latency_us <= 10_000:
        raise ValueError(f"latency_us={latency_us!r} must be in [0, 10000] (us)")
    s = sitl.Sitl(recovery=recovery)
    s.set("motor_latency_us", latency_us)
    env = rock.RockEnv(coast_steps=0, command_period_s=None, max_lean_deg=0.0,
                       episode_s=time_limit_s)
    operator, lap = tape_operator(MODES[mode][0], stick)
    station = sitl.Station(seed=seed)
    try:
        env.reset(seed=seed, options={"position": rectangle.CORNERS[0], "yaw": 0.0,
                                      "command": (1.0, 0.0)})
        log = sitl.cosimulate(env, s, station, time_limit_s, operator=operator,
                              until=lambda t_s, state: lap["completed"])
    finally:
        env.close()
    path = log["position"][3::4, :2]                 # the end of every control step
    passed = int(np.searchsorted(rectangle.EDGE_START_M[1:], lap["progress"], side="right"))
    result = rectangle.lap_figures(path, lap["completed"], len(path) * env.params.control_period_s,
                                   passed, {"controller": f"firmware {mode}",
                                            "seed": seed, "stick": stick})
    heard = [fields for _, fields in station.heard[1:]]      # the first reports the boot
    result.update({f"median_{k}": int(np.median([f[k] for f in heard])) for k in
                   ("sense_us", "loop_us", "inference_us")})
    result.update(longest_loop_us=max(f["loop_us"] for f in heard), overruns=heard[-1]["overruns"],
                  stall_kicks=heard[-1]["stall_kicks"], motor_missed=heard[-1]["motor_missed"],
                  reboots=s.boots - 1, serial=log["serial"])
    if plot:
        import matplotlib.pyplot as plt
        fig, ax = plt.subplots(figsize=(6, 4.5))
        closed = np.vstack([rectangle.CORNERS, rectangle.CORNERS[:1]])
        ax.plot(closed[:, 0], closed[:, 1], color="tab:blue", lw=6, alpha=0.4, label="tape")
        ax.plot(path[:, 0], path[:, 1], color="goldenrod", lw=1.5, label="robot path")
        ax.set_aspect("equal")
        ax.set_title(f"rock.ino in the loop, {mode} mode: {result['time_s']:.1f} s")
        ax.legend(loc="center", fontsize=8)
        result["figure"] = fig
        result["plot"] = examples.save(fig, out_dir, "firmware_loop",
                                       f"firmware_loop_{mode}.png")
    return result


def delay_params(mode, latency_us=0) -> robot.RockParams:
    """The simulator's firmware loop with the firmware's delay in mode (weights in flash), the
    module answering latency_us late, on the 3 ms physics grid: the Python lap beside the
    firmware's."""
    budget = dict(firmware.FIRMWARE_BUDGET_US, motor_latency=latency_us)
    params = robot.RockParams(firmware_loop=True)
    delay_s = firmware.firmware_delay_s(mode, "flash", budget)
    grid = params.physics_dt_s
    return robot.RockParams(firmware_loop=True, action_delay_s=min(
        grid * round(delay_s / grid), params.control_period_s))


SHOWN = ("controller", "seed", "completed", "time_s", "mean_speed_m_s", "cross_track_rms_m",
         "cross_track_max_m")
FIRMWARE_SHOWN = ("median_sense_us", "median_loop_us", "median_inference_us", "longest_loop_us",
                  "overruns", "stall_kicks", "motor_missed", "reboots")


def compare(modes=("projection", "policy"), seeds=(0, 1, 2), time_limit_s=120.0,
            stick=robot.STICK_PRECISE, recovery=True, latency_us=0) -> list:
    """Each mode's lap with the firmware and in Python, per seed, printed one line each, then
    how many laps each completed and their times."""
    rows = []
    for mode in modes:
        for seed in seeds:
            firmware_lap = run(mode, seed, time_limit_s, stick=stick, recovery=recovery,
                               latency_us=latency_us)
            with contextlib.redirect_stdout(io.StringIO()):      # printed below, as a row
                python_lap = rectangle.run(MODES[mode][1], seed=seed, plot=False,
                                           time_limit_s=time_limit_s, stick=stick,
                                           recovery=recovery, params=delay_params(mode, latency_us))
            python_lap["seed"] = seed
            for lap in (firmware_lap, python_lap):
                print({key: lap.get(key) for key in SHOWN + (FIRMWARE_SHOWN if lap is
                                                                firmware_lap else ())})
            rows.append((firmware_lap, python_lap))
    for mode in modes:
        for k, side in enumerate(("firmware", "python")):
            laps = [r[k] for r in rows if r[0]["controller"].endswith(mode)]
            times = [lap["time_s"] for lap in laps if lap["completed"]]
            print(f"{mode}, {side}: {len(times)} of {len(laps)} laps completed" +
                  (f", lap time {np.mean(times):.2f} s (min {min(times):.2f}, max "
                   f"{max(times):.2f})" if times else ""))
    return rows


if __name__ == "__main__":
    parser = examples.cli(__doc__, seed=False, outputs=False)
    parser.add_argument("--modes", nargs="+", default=["projection", "policy"],
                        choices=sorted(MODES))
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    parser.add_argument("--stick", type=examples.stick_arg, default=robot.STICK_PRECISE,
                        help=f"the stick's deflection: {robot.STICK_PRECISE} (default: the tape "
                             f"on flat ground) the precise gait, {robot.STICK_FULL} the fast one")
    parser.add_argument("--latency-us", type=int, default=0,
                        help="the motor module's own reply latency, us, 0-10000 (default 0)")
    examples.recovery_flag(parser)
    args = parser.parse_args()
    if not 0 <= args.latency_us <= 10_000:
        parser.error(f"--latency-us {args.latency_us}: must be in [0, 10000]")
    compare(args.modes, args.seeds, stick=args.stick, recovery=args.recovery,
            latency_us=args.latency_us)
