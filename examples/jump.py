"""ROCK jumps (paper section III-B, after Buzhardt et al. 2023): full voltage spins the pendulum
up, its centripetal pull lifts the shell off the ground. Same motor model as rolling, from rest.

    python examples/jump.py              # the default manoeuvre: its figures and runs/jump/jump.png
    python examples/jump.py --sweep      # spin-up times x start angles: the height allowed
"""

import math

if __name__ == "__main__":  # a run starts here: pin the CPU kernels before numpy and torch load
    import cpu; cpu.pin()  # noqa: E702
import numpy as np
import pybullet as p

import examples
import robot
import rock

MANEUVER = robot.JumpManeuver()


def contacts(env: rock.RockEnv) -> int:
    """Contact points between the shell and the ground now."""
    return len(p.getContactPoints(env.robot, env.ground, physicsClientId=env.client))


def clearance_m(env: rock.RockEnv) -> float:
    """Height of the shell's lowest point above flat ground (the collision hull's lowest vertex)."""
    position, quat = p.getBasePositionAndOrientation(env.robot, physicsClientId=env.client)
    rotation = robot.rotation_matrix(quat)
    offset = rotation @ env.com_shift_m                   # the base pose is the centre of mass's
    lowest = (env.collision_mesh.vertices @ rotation.T)[:, 2].min()
    return position[2] - offset[2] + lowest - env.ground_offset_m


def run(
    plot=True,
    volts=MANEUVER.volts,
    spin_s=MANEUVER.spin_s,
    start_angle=MANEUVER.start_angle_rad,
    seed=0,
    after_s=1.0,
    out_dir=None,
) -> dict:
    """One jump from rest. Airborne means no contact point at all between shell and ground.
    Returns the figures, the time series (t_s, clearance_m, pendulum_rad_s, airborne) and the plot.
    """
    env = rock.RockEnv(coast_steps=0, command_period_s=None, max_lean_deg=0.0)
    try:
        env.reset(seed=seed, options={"yaw": 0.0, "motor_angle": start_angle})
        for _ in range(40):                       # settle at rest, motor holding still
            env.step([0.0])
        dt = env.params.control_period_s
        spin_steps = int(round(spin_s / dt))
        rows = []
        for k in range(spin_steps + int(round(after_s / dt))):
            env.apply_volts(volts if k < spin_steps else 0.0)
            rows.append((k * dt, clearance_m(env), env.state().motor_velocity, contacts(env)))
    finally:
        env.close()
    t, clearance, speed, touching = (np.array(column) for column in zip(*rows))
    airborne = touching == 0
    longest, run_length = 0, 0
    for flying in airborne:
        run_length = run_length + 1 if flying else 0
        longest = max(longest, run_length)
    apex = float(clearance[airborne].max()) if airborne.any() else 0.0
    params = robot.RockParams()
    total_kg = params.shell_wall_mass_kg + params.core_mass_kg + params.pendulum_mass_kg
    # Lift-off needs the pendulum's centripetal pull m r w^2 to exceed the robot's weight.
    lift_off = math.sqrt(total_kg * 9.81 / (params.pendulum_mass_kg * params.pendulum_offset_m))
    result = {"left_ground": bool(airborne.any()), "airborne_ms": round(longest * dt * 1000, 1),
              "apex_clearance_m": round(apex, 4),
              "max_pendulum_speed_rad_s": round(float(np.abs(speed).max()), 1),
              "lift_off_speed_estimate_rad_s": round(lift_off, 1)}
    print(result)
    result["series"] = {
        "t_s": t,
        "clearance_m": clearance,
        "pendulum_rad_s": speed,
        "airborne": airborne,
    }
    if plot:
        import matplotlib.pyplot as plt
        fig, ax = plt.subplots(figsize=(7, 3.5))
        ax.plot(t, clearance * 1000, label="lowest point of the shell above ground (mm)")
        ax.fill_between(t, 0, clearance.max() * 1000, where=airborne, color="tab:green", alpha=0.15,
                        label="airborne")
        ax.set_xlabel("time from spin-up (s)")
        ax.set_ylabel("clearance (mm)")
        ax2 = ax.twinx()
        ax2.plot(t, speed, color="tab:red", lw=1, label="pendulum speed (rad/s)")
        ax2.set_ylabel("pendulum speed (rad/s)")
        ax.set_title(f"jump: {volts:.0f} V for {spin_s:.2f} s: {result['airborne_ms']:.0f} ms "
                     f"airborne, apex {apex * 1000:.0f} mm")
        handles = ax.get_legend_handles_labels()[0] + ax2.get_legend_handles_labels()[0]
        ax2.legend(handles=handles, loc="upper right", fontsize=8)   # over the empty late part
        result["figure"], result["plot"] = fig, examples.save(fig, out_dir, "jump", "jump.png")
    return result


def sweep(spins=(0.12, 0.24, 0.36, 0.48, 0.6, 0.72),
          angles=(0.0, math.pi / 2, math.pi, -math.pi / 2), seed=0) -> list:
    """Airborne time and apex for each spin-up time and start angle."""
    rows = []
    for spin_s in spins:
        for angle in angles:
            r = run(plot=False, spin_s=spin_s, start_angle=angle, seed=seed)
            r.pop("series")
            rows.append({"spin_s": spin_s, "start_angle_rad": round(angle, 3), **r})
    return rows


if __name__ == "__main__":
    parser = examples.cli(__doc__)
    parser.add_argument("--sweep", action="store_true", help="spin-up times x start angles")
    args = parser.parse_args()
    examples.script_backend()
    if args.sweep:
        for row in sweep(seed=args.seed):
            keys = ("spin_s", "start_angle_rad", "airborne_ms", "apex_clearance_m")
            print({k: row[k] for k in keys})
    else:
        run(seed=args.seed, out_dir=examples.DOCS if args.docs else args.out_dir)
