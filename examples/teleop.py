"""Drive ROCK yourself in the PyBullet GUI, as the operator did with the joystick (needs a display).

    python examples/teleop.py     # arrows: direction | f: full <-> precise stick | c: centre
                                  # (coast) | p: projection <-> policy | j: jump | r | q

The stick starts at full deflection (robot.STICK_FULL); f toggles it between full and
robot.STICK_PRECISE (the shipped policy, trained with both gaits, docs/concepts/the_stick.md, then
keeps the course closely), c centres it (action 0 until an
arrow or f is pressed; f from centred gives full stick). The camera follows the robot; the green
line is the command the policy sees (its length the deflection).
"""

import time

if __name__ == "__main__":  # a run starts here: pin the CPU kernels before numpy and torch load
    import cpu; cpu.pin()  # noqa: E702
import numpy as np
import pybullet as p

import examples
import robot
import rock

ARROWS = {
    p.B3G_UP_ARROW: (0, 1),
    p.B3G_DOWN_ARROW: (0, -1),
    p.B3G_LEFT_ARROW: (-1, 0),
    p.B3G_RIGHT_ARROW: (1, 0),
}


def stick_from_keys(keys: dict, direction, deflection) -> tuple:
    """(direction, deflection) after this frame's keys: arrows set the direction, f toggles the
    deflection between STICK_PRECISE and STICK_FULL, c centres the stick (deflection 0) and an
    arrow brings it back to the precise gait."""
    triggered = {k for k, state in keys.items() if state & p.KEY_WAS_TRIGGERED}
    held = direction_from_keys(keys, None)
    if ord("f") in triggered:
        deflection = robot.STICK_PRECISE if deflection == robot.STICK_FULL else robot.STICK_FULL
    if ord("c") in triggered:
        deflection = 0.0
    elif held is not None and deflection == 0.0:
        deflection = robot.STICK_PRECISE
    return (direction if held is None else held), deflection


def direction_from_keys(keys: dict, current) -> np.ndarray:
    """The arrows held down, added up (two give a diagonal); none held, or opposite ones, keep
    the current one (None when current is None)."""
    total = np.zeros(2)
    for key, vector in ARROWS.items():
        if keys.get(key, 0) & p.KEY_IS_DOWN:
            total += vector
    norm = np.linalg.norm(total)
    if norm > 0:
        return total / norm
    return None if current is None else np.asarray(current, dtype=float)


def load_controllers(recovery=True) -> dict:
    """The projection controller and the shipped policy, each in robot.StallRecovery (recovery)."""
    controllers = {"projection": robot.ProjectionController()}
    try:
        import agent
        controllers["policy"] = agent.load_policy(agent.SHIPPED_POLICY)
    except (FileNotFoundError, ValueError) as error:
        print(f"teleop: no learned policy ({error}); projection controller only")
    return {name: robot.StallRecovery(c) if recovery else c for name, c in controllers.items()}


def run(terrain="flat", max_steps=None, seed=0, render_mode="human", recovery=True) -> dict:
    """Until q (or max_steps control steps) in the GUI; render_mode=None runs it headless (no keys).
    Returns the steps taken and the path (N, 2)."""
    env = rock.RockEnv(
        render_mode=render_mode,
        terrain=terrain,
        coast_steps=0,
        command_period_s=None,
        max_lean_deg=0.0,
        episode_s=1e5,
    )
    controllers = load_controllers(recovery)
    names = list(controllers)
    active = 0
    jump = robot.JumpManeuver()
    direction, deflection = np.array([1.0, 0.0]), robot.STICK_FULL
    obs, info = env.reset(seed=seed, options={"yaw": 0.0, "command": deflection * direction})
    line, path = -1, [info["position"][:2]]
    print(__doc__)
    try:
        steps = 0
        while p.isConnected(env.client) and (max_steps is None or steps < max_steps):
            steps += 1
            start = time.time()
            keys = p.getKeyboardEvents(physicsClientId=env.client)
            triggered = {k for k, state in keys.items() if state & p.KEY_WAS_TRIGGERED}
            if ord("q") in triggered:
                break
            if ord("r") in triggered:
                direction, deflection = np.array([1.0, 0.0]), robot.STICK_FULL
                obs, info = env.reset(options={"yaw": 0.0, "command": deflection * direction})
            if ord("p") in triggered:
                active = (active + 1) % len(names)
                print("controller:", names[active])
            if ord("j") in triggered:
                env.apply_volts(
                    jump.volts, steps=int(round(jump.spin_s / env.params.control_period_s))
                )
            direction, deflection = stick_from_keys(keys, direction, deflection)
            env.set_command(deflection * direction)
            controller, stick = controllers[names[active]], deflection * direction
            obs, _, terminated, _, info = env.step(
                controller(obs, stick) if recovery else controller(obs))
            if terminated:
                print("episode ended:", info["reason"])
                obs, info = env.reset()
            position = info["position"]
            path.append(position[:2])
            shown = np.zeros(2) if env.centred else env.command
            tip = position + 0.4 * np.array([*shown, 0.0])
            line = p.addUserDebugLine(position, tip, [0, 0.8, 0], 3, replaceItemUniqueId=line,
                                      physicsClientId=env.client)
            if render_mode == "human":                       # real time for the person at the keys
                time.sleep(max(0.0, env.params.control_period_s - (time.time() - start)))
    finally:
        env.close()
    return {"steps": steps, "path": np.array(path)}


if __name__ == "__main__":
    parser = examples.cli(__doc__, outputs=False)
    parser.add_argument("--terrain", default="flat", choices=["flat", "rough"])
    examples.recovery_flag(parser)
    args = parser.parse_args()
    run(args.terrain, seed=args.seed, recovery=args.recovery)
