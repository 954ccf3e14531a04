"""The robot on screen: a lap of the rectangle seen from above, a turn and a jump, as GIFs.

    python examples/animation.py                   # runs/animation/lap.gif, turn.gif, jump.gif
    python examples/animation.py --docs            # the lap into docs/lap.gif (the README's top)

PyBullet's TinyRenderer draws each frame headless (getCameraImage, no GUI, as RockEnv renders
rgb_array); matplotlib's animation writes the GIF with Pillow, which matplotlib brings. The lap is
examples/rectangle.py's (the shipped policy at the precise stick, the tape operator), filmed from
4.5 m straight above, so the ground maps onto the picture evenly and the tape and the path so far
are drawn over it in metres; the turn and the jump are examples/snapshots.py's frames in motion.
"""
import os

if __name__ == "__main__":  # a run starts here: pin the CPU kernels before numpy and torch load
    import cpu; cpu.pin()  # noqa: E702
import numpy as np
import pybullet as p

import examples
from examples import rectangle, snapshots

WIDTH, HEIGHT = 400, 300
HALF_M = (2.0, 1.5)
"""The ground the lap's picture covers about the rectangle's centre: x +-2 m, y +-1.5 m."""
CAMERA_HEIGHT_M = 4.5


def top_view(env) -> np.ndarray:
    """An (HEIGHT, WIDTH, 3) picture of the ground within HALF_M of the origin, from above."""
    cid = env.client
    view = p.computeViewMatrix([0, 0, CAMERA_HEIGHT_M], [0, 0, 0], [0, 1, 0], physicsClientId=cid)
    fov_deg = np.degrees(2 * np.arctan(HALF_M[1] / CAMERA_HEIGHT_M))           # vertical
    projection = p.computeProjectionMatrixFOV(fov_deg, WIDTH / HEIGHT, 0.1, 10,
                                              physicsClientId=cid)
    _, _, rgba, _, _ = p.getCameraImage(WIDTH, HEIGHT, view, projection,
                                        renderer=p.ER_TINY_RENDERER, physicsClientId=cid)
    return np.asarray(rgba, dtype=np.uint8).reshape(HEIGHT, WIDTH, 4)[:, :, :3]


def lap_frames(controller="policy", seed=0, every=8) -> dict:
    """rectangle.run's lap, a picture from above every `every` control steps, with the path."""
    frames, path = [], []

    def film(env):
        path.append(np.array(env.state().position[:2]))
        if (len(path) - 1) % every == 0:
            frames.append((top_view(env), len(path)))
    lap = rectangle.run(controller, seed=seed, plot=False, on_step=film, render_mode="rgb_array")
    return {"frames": frames, "path": np.array(path), "lap": lap, "every": every}


def save_gif(frames, fps, path, draw=None, size_in=(4, 3)) -> str:
    """frames (pictures) as a GIF at fps; draw(ax, k) adds to frame k (the tape, the path)."""
    import matplotlib.pyplot as plt
    from matplotlib import animation
    fig = plt.figure(figsize=size_in, dpi=100)
    ax = fig.add_axes([0, 0, 1, 1])

    def show(k):
        ax.clear()
        ax.set_axis_off()
        ax.imshow(frames[k], extent=None if draw is None else
                  [-HALF_M[0], HALF_M[0], -HALF_M[1], HALF_M[1]])
        if draw is not None:
            draw(ax, k)
    movie = animation.FuncAnimation(fig, show, frames=len(frames))
    movie.save(path, writer=animation.PillowWriter(fps=fps))
    plt.close(fig)
    return path


def run(controller="policy", seed=0, every=8, out_dir=None, docs=False) -> dict:
    """The three GIFs (the lap into docs/ with docs); returns their paths, sizes and the lap."""
    out = examples.output_dir(out_dir, "animation")
    filmed = lap_frames(controller, seed, every)
    pictures = [picture for picture, _ in filmed["frames"]]
    closed = np.vstack([rectangle.CORNERS, rectangle.CORNERS[:1]])

    def tape_and_path(ax, k):
        ax.plot(closed[:, 0], closed[:, 1], color="tab:blue", lw=3, alpha=0.5)
        ax.plot(*filmed["path"][:filmed["frames"][k][1]].T, color="goldenrod", lw=1)
    dt_s = 0.012
    lap_path = os.path.join(examples.DOCS if docs else out, "lap.gif")
    paths = {"lap": save_gif(pictures, 1 / (every * dt_s), lap_path, tape_and_path)}  # real time
    turn, *_ = snapshots.turning_frames(seconds=3.0, every_s=0.06, seed=seed)
    paths["turn"] = save_gif([rgb.astype(np.uint8) for rgb, *_ in turn], round(1 / 0.06),
                             os.path.join(out, "turn.gif"), size_in=(6.4, 4))
    jump_, _ = snapshots.jump_frames(every_s=0.012, seed=seed)
    paths["jump"] = save_gif([rgb.astype(np.uint8) for rgb, *_ in jump_], 20,
                             os.path.join(out, "jump.gif"), size_in=(6.4, 4))
    sizes = {name: os.path.getsize(path) for name, path in paths.items()}
    print(f"lap: {len(pictures)} frames, {filmed['lap']['time_s']:.1f} s; "
          + ", ".join(f"{paths[n]} {sizes[n] / 1e6:.2f} MB" for n in paths))
    return {"paths": paths, "bytes": sizes, "lap_frames": len(pictures), "lap": filmed["lap"]}


if __name__ == "__main__":
    parser = examples.cli(__doc__)
    parser.add_argument("--every", type=int, default=8, help="control steps per lap frame")
    args = parser.parse_args()
    examples.script_backend()
    run(seed=args.seed, every=args.every, out_dir=args.out_dir, docs=args.docs)
