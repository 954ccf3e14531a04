"""Overlaid snapshots of ROCK turning and jumping, like the paper's Fig. 1, rendered headless.

    python examples/snapshots.py        # writes runs/snapshots/snapshots_turn.png and _jump.png

PyBullet's TinyRenderer draws each frame (getCameraImage, no GUI); the robot's pixels (from the
segmentation mask) are pasted onto the first frame, older ones fainter, so one picture shows the
motion.
"""
import os

if __name__ == "__main__":  # a run starts here: pin the CPU kernels before numpy and torch load
    import cpu; cpu.pin()  # noqa: E702
import numpy as np
import pybullet as p

import examples
import robot
import rock
from examples import jump

WIDTH, HEIGHT = 640, 400


def _camera(env, eye, target):
    """One rendered frame: (rgb, robot mask, a function world point (3,) -> pixel (x, y))."""
    view = p.computeViewMatrix(eye, target, [0, 0, 1], physicsClientId=env.client)
    projection = p.computeProjectionMatrixFOV(45, WIDTH / HEIGHT, 0.05, 30,
                                              physicsClientId=env.client)
    _, _, rgba, _, segmentation = p.getCameraImage(
        WIDTH, HEIGHT, view, projection, renderer=p.ER_TINY_RENDERER, physicsClientId=env.client)
    rgb = np.asarray(rgba, dtype=np.uint8).reshape(HEIGHT, WIDTH, 4)[:, :, :3].astype(float)
    matrix = np.array(projection).reshape(4, 4).T @ np.array(view).reshape(4, 4).T  # column-major

    def pixel(point):
        clip = matrix @ np.append(point, 1.0)
        x, y = clip[:2] / clip[3]
        return np.array([(x + 1) / 2 * WIDTH, (1 - y) / 2 * HEIGHT])
    return rgb, np.asarray(segmentation).reshape(HEIGHT, WIDTH) == env.robot, pixel


def overlay(frames) -> np.ndarray:
    """frames: (rgb, robot_mask) pairs, oldest first. Later frames drawn over earlier, older
    ones faded."""
    canvas = frames[0][0].copy()
    background = frames[0][0].copy()
    for k, (rgb, mask, *_) in enumerate(frames):
        alpha = 0.35 + 0.65 * k / max(1, len(frames) - 1)
        canvas[mask] = alpha * rgb[mask] + (1 - alpha) * background[mask]
    return canvas.astype(np.uint8)


def _controller():
    """The shipped policy if there is one (the paper's figure shows the learned controller),
    else projection."""
    try:
        import agent
        return agent.load_policy(agent.SHIPPED_POLICY)
    except FileNotFoundError:
        return robot.ProjectionController()


def turning_frames(seconds=3.0, every_s=0.3, seed=0, roll_in_s=3.0):
    """Frames of the robot turning from +x to a +y command, every every_s; returns the frames,
    their times (s, from the command), the world positions, and the heading change (deg)."""
    env = rock.RockEnv(render_mode="rgb_array", coast_steps=0, command_period_s=None,
                       max_lean_deg=0.0, episode_s=roll_in_s + seconds + 1.0)
    frames, times, positions, headings = [], [], [], []
    try:
        obs, _ = env.reset(seed=seed, options={"yaw": 0.0, "command": (1.0, 0.0),
                                               "motor_angle": 0.0})
        controller = _controller()
        dt = env.params.control_period_s
        for _ in range(int(round(roll_in_s / dt))):                # rolling along +x first
            obs, *_, info = env.step(controller(obs))
            headings = (headings + [info["velocity"][:2]])[-25:]
        before = np.mean(headings, axis=0)
        env.set_command((0.0, 1.0))                                # then the command turns left
        start = np.array(env.state().position)
        eye, target = start + [0.5, -1.2, 2.2], start + [0.5, 0.6, 0.0]
        for k in range(int(round(seconds / dt))):
            if k % int(round(every_s / dt)) == 0:
                frames.append(_camera(env, eye, target))
                times.append(k * dt)
                positions.append(np.array(env.state().position))
            obs, *_, info = env.step(controller(obs))
            headings = (headings + [info["velocity"][:2]])[-25:]
        after = np.mean(headings, axis=0)
    finally:
        env.close()
    turn = np.degrees(np.arctan2(after[1], after[0]) - np.arctan2(before[1], before[0]))
    return frames, times, positions, float((turn + 180) % 360 - 180)


def jump_frames(every_s=0.036, seed=0):
    """Frames of the jump from the side; returns the frames, the shell's centre before the jump,
    and the time series of examples/jump.py for the same seed."""
    env = rock.RockEnv(render_mode="rgb_array", coast_steps=0, command_period_s=None,
                       max_lean_deg=0.0)
    frames = []
    try:
        env.reset(seed=seed, options={"yaw": 0.0, "motor_angle": jump.MANEUVER.start_angle_rad})
        for _ in range(40):
            env.step([0.0])
        start = np.array(env.state().position)
        eye, target = start + [0.0, -1.0, 0.15], start + [0.0, 0.0, 0.12]
        dt = env.params.control_period_s
        spin_steps = int(round(jump.MANEUVER.spin_s / dt))
        for k in range(spin_steps + 20):
            if k >= 15 and k % int(round(every_s / dt)) == 0:
                frames.append(_camera(env, eye, target))
            env.apply_volts(jump.MANEUVER.volts if k < spin_steps else 0.0)
    finally:
        env.close()
    return frames, start


def run(plot=True, out_dir=None, seconds=3.0, seed=0) -> dict:
    """Both overlays, annotated; returns frame counts, robot pixels, the turn (deg), the jump's
    apex, the images, the figures and (plot) their paths."""
    import matplotlib.pyplot as plt
    turn, times, positions, turned_deg = turning_frames(seconds, seed=seed)
    leap, start = jump_frames(seed=seed)
    apex_m = jump.run(plot=False, seed=seed)["apex_clearance_m"]
    result = {"turn_frames": len(turn), "jump_frames": len(leap), "turn_deg": round(turned_deg, 1),
              "jump_apex_m": apex_m,
              "turn_robot_pixels": int(sum(mask.sum() for _, mask, _ in turn)),
              "jump_robot_pixels": int(sum(mask.sum() for _, mask, _ in leap))}
    for name, frames in (("turn", turn), ("jump", leap)):
        result[f"{name}_image"] = image = overlay(frames)
        if not plot:
            continue
        fig, ax = plt.subplots(figsize=(WIDTH / 80, HEIGHT / 80))
        ax.imshow(image)
        ax.set_axis_off()
        pixel = frames[0][2]
        if name == "turn":
            for (_, mask, _), t in zip(frames, times):             # each snapshot's time stamp
                ys, xs = np.nonzero(mask)
                if len(xs):
                    ax.annotate(f"{t:.1f} s", (xs.mean(), ys.min()), ha="center", va="bottom",
                                fontsize=7, color="white", xytext=(0, 3),
                                textcoords="offset points")
            tail = pixel(positions[0] + [0.0, 0.15, 0.0])
            head = pixel(positions[0] + [0.0, 0.65, 0.0])
            ax.annotate("", head, tail, arrowprops={"arrowstyle": "->", "color": "cyan", "lw": 2})
            ax.annotate("command (+y) from t = 0", head, color="cyan", fontsize=8,
                        xytext=(5, 0), textcoords="offset points")
            ax.set_title(f"{type(_controller()).__name__}: the command turns 90 deg at t = 0; the "
                         f"velocity turns {turned_deg:.0f} deg in {seconds:.0f} s", fontsize=9)
        else:
            ground = start - [0.0, 0.0, start[2]]                  # the floor under the robot
            x = pixel(ground + [-0.22, 0.0, 0.0])[0]
            bottom, top = pixel(ground + [-0.22, 0, 0])[1], pixel(ground + [-0.22, 0, 0.10])[1]
            ax.plot([x, x], [bottom, top], color="black", lw=1.5)  # a 10 cm height scale
            for height_cm in (0, 5, 10):
                y = pixel(ground + [-0.22, 0.0, height_cm / 100])[1]
                ax.plot([x - 5, x + 5], [y, y], color="black", lw=1.5)
                ax.annotate(f"{height_cm} cm", (x - 8, y), ha="right", va="center", fontsize=8,
                            color="black", weight="bold")
            y = pixel(ground + [-0.22, 0.0, apex_m])[1]           # the measured apex
            ax.plot([x, pixel(ground + [0.2, 0.0, apex_m])[0]], [y, y], "k--", lw=1)
            ax.annotate("apex of the shell's lowest point", (x + 10, y), va="bottom", fontsize=7)
            ax.set_title(f"jump: {jump.MANEUVER.volts:.0f} V for {jump.MANEUVER.spin_s:.2f} s; "
                         f"measured apex of the shell's lowest point {apex_m * 100:.1f} cm "
                         "(examples/jump.py)", fontsize=9)
        fig.tight_layout()
        result[f"{name}_figure"] = fig
        result[f"{name}_plot"] = examples.save(fig, out_dir, "snapshots", f"snapshots_{name}.png")
    print({k: v for k, v in result.items() if not k.endswith(("_image", "_figure"))})
    return result


if __name__ == "__main__":
    args = examples.cli(__doc__).parse_args()
    examples.script_backend()
    run(seed=args.seed, out_dir=examples.DOCS if args.docs else args.out_dir)
