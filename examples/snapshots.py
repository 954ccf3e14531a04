"""Overlaid snapshots of ROCK turning and jumping, like the paper's Fig. 1, rendered headless.

    python examples/snapshots.py        # writes runs/snapshots/snapshots_turn.png and _jump.png

PyBullet's TinyRenderer draws each frame (getCameraImage, no GUI); the robot's pixels (from the
segmentation mask) are pasted onto the first frame, older ones fainter, so one picture shows the
motion.
"""
import os

import numpy as np
import pybullet as p

import examples
import rock
from examples import jump

WIDTH, HEIGHT = 640, 400


def _camera(env, eye, target):
    view = p.computeViewMatrix(eye, target, [0, 0, 1], physicsClientId=env.client)
    projection = p.computeProjectionMatrixFOV(
        45, WIDTH / HEIGHT, 0.05, 30, physicsClientId=env.client
    )
    _, _, rgba, _, segmentation = p.getCameraImage(
        WIDTH, HEIGHT, view, projection, renderer=p.ER_TINY_RENDERER, physicsClientId=env.client
    )
    rgb = np.asarray(rgba, dtype=np.uint8).reshape(HEIGHT, WIDTH, 4)[:, :, :3].astype(float)
    return rgb, np.asarray(segmentation).reshape(HEIGHT, WIDTH) == env.robot


def overlay(frames) -> np.ndarray:
    """frames: (rgb, robot_mask) pairs, oldest first. Later frames drawn over earlier, older
    ones faded."""
    canvas = frames[0][0].copy()
    background = frames[0][0].copy()
    for k, (rgb, mask) in enumerate(frames):
        alpha = 0.35 + 0.65 * k / max(1, len(frames) - 1)
        canvas[mask] = alpha * rgb[mask] + (1 - alpha) * background[mask]
    return canvas.astype(np.uint8)


def _controller():
    """The shipped policy if there is one (the paper's figure shows the learned controller),
    else projection."""
    try:
        import train
        return train.load_policy(train.SHIPPED_POLICY)
    except FileNotFoundError:
        return rock.ProjectionController()


def turning_frames(seconds=3.0, every_s=0.3, seed=0):
    env = rock.RockEnv(
        render_mode="rgb_array", coast_steps=0, command_period_s=None, max_lean_deg=0.0
    )
    frames = []
    try:
        obs, _ = env.reset(
            seed=seed, options={"yaw": 0.0, "command": (1.0, 0.0), "motor_angle": 0.0}
        )
        controller = _controller()
        for _ in range(60):                                   # get rolling along +x first
            obs, *_ = env.step(controller(obs))
        env.set_command((0.0, 1.0))                           # then turn left, 90 degrees
        start = np.array(env.state().position)
        eye, target = start + [0.5, -1.2, 2.2], start + [0.5, 0.6, 0.0]
        dt = env.params.control_period_s
        for k in range(int(seconds / dt)):
            if k % int(round(every_s / dt)) == 0:
                frames.append(_camera(env, eye, target))
            obs, *_ = env.step(controller(obs))
    finally:
        env.close()
    return frames


def jump_frames(every_s=0.036, seed=0):
    env = rock.RockEnv(
        render_mode="rgb_array", coast_steps=0, command_period_s=None, max_lean_deg=0.0
    )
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
    return frames


def run(plot=True, out_dir=None, seconds=3.0, seed=0) -> dict:
    """Both overlays; returns frame counts, robot pixels, the images and (plot) their paths."""
    import matplotlib.pyplot as plt
    result = {}
    for name, frames in (
        ("turn", turning_frames(seconds, seed=seed)),
        ("jump", jump_frames(seed=seed)),
    ):
        image = overlay(frames)
        result[f"{name}_frames"] = len(frames)
        result[f"{name}_robot_pixels"] = int(sum(mask.sum() for _, mask in frames))
        result[f"{name}_image"] = image
        if plot:
            path = os.path.join(examples.output_dir(out_dir, "snapshots"), f"snapshots_{name}.png")
            plt.imsave(path, image)
            result[f"{name}_plot"] = path
    print({k: v for k, v in result.items() if not k.endswith("_image")})
    return result


if __name__ == "__main__":
    args = examples.cli(__doc__).parse_args()
    examples.script_backend()
    run(seed=args.seed, out_dir=examples.DOCS if args.docs else args.out_dir)
