"""The figures of docs/concepts/, each drawn from the library's own functions, and the numbers the
pages quote (a worked projection angle, a worked GAE, the int8 input grid, layer equalisation).

    python examples/concept_figures.py          # writes runs/concept_figures/*.png, prints numbers
    python examples/concept_figures.py --docs   # the same into docs/concepts/

Figures: projection_geometry.png and projection_singularity.png (robot.projection_angle, paper
eq. 1-2), body_frame.png (shell.make_shell, robot.OBS_SPEC), ppo_clip_gae.png (the formulas of
train.ppo_loss's clipped surrogate, GAE's weights and train.update's KL rule), teacher_ramp.png
(recipe.teacher_actions), int8_input.png and equalisation.png (deploy.quantize,
deploy.equalize on the shipped policy).
"""
import math
import os

if __name__ == "__main__":  # a run starts here: pin the CPU kernels before numpy and torch load
    import cpu; cpu.pin()  # noqa: E702
import numpy as np

import examples
import robot
import shell

LEAN_DEG = 30.0
"""Worked example: the motor axis raised this far above horizontal (w_z = sin 30 deg = 0.5)."""
COMMAND_DEG = 45.0
"""Worked example: the command this far from the rolling direction +x, towards +y."""
OFFSETS_DEG = (0.0, 5.0, 20.0, 90.0)
"""Commands off the rolling direction in the singularity sweep (90: along the motor axis)."""


def side_pose(lean_deg) -> np.ndarray:
    """Body-to-world rotation of the robot lying on its side, rolling direction +x, motor axis w
    raised lean_deg above horizontal about x: u = (1, 0, 0), v = (0, sin a, -cos a),
    w = (0, cos a, sin a)."""
    lying = shell.rotation([1, 0, 0], -math.pi / 2)                  # w along +y, u along +x
    return shell.rotation([1, 0, 0], math.radians(lean_deg)) @ lying


def projection_example(lean_deg=LEAN_DEG, command_deg=COMMAND_DEG, offset_m=None) -> dict:
    """Paper eq. 1-2 for one pose, written out term by term beside robot.projection_angle."""
    offset_m = robot.RockParams().pendulum_offset_m if offset_m is None else offset_m
    rotation = side_pose(lean_deg)
    quat = robot.quat_from_matrix(rotation)                                     # (x, y, z, w)
    u, v, w = robot.rotation_matrix(quat).T                   # columns: u, v, w in the world
    d = np.array([math.cos(math.radians(command_deg)), math.sin(math.radians(command_deg))])
    a = u[0] * d[1] - u[1] * d[0]                                     # eq. (2), first argument
    b = v[1] * d[0] - v[0] * d[1]                                     # eq. (2), second argument
    theta_eq2 = math.atan2(a, b) + (math.pi if w[2] < 0 else 0.0)
    theta = robot.projection_angle(quat, d)
    pendulum = offset_m * (math.cos(theta) * u + math.sin(theta) * v)           # p, metres
    ground = pendulum[:2]                                                       # proj_G(p)
    turned = np.array([-d[1], d[0], 0.0])                      # d turned 90 deg in the ground
    reach = math.sqrt(max(0.0, 1 - float(w @ turned) ** 2))    # |(eq. 2's two arguments)|
    return {"lean_deg": lean_deg, "command_deg": command_deg, "quat_xyzw": quat, "u": u, "v": v,
            "w": w, "command": d, "a": a, "b": b, "theta_eq2": theta_eq2, "theta": theta,
            "pendulum_m": pendulum, "ground_m": ground,
            "cross": float(ground[0] * d[1] - ground[1] * d[0]),        # 0: along d (eq. 1)
            "lambda_m": float(ground @ d),                              # > 0 (eq. 1)
            "lambda_closed_m": offset_m * abs(w[2]) / reach if reach > 1e-12 else math.nan,
            "offset_m": offset_m}


def singularity_sweep(offsets_deg=OFFSETS_DEG, leans_deg=None) -> dict:
    """theta and lambda / r (the share of the pendulum's reach that eq. 1 puts along d) over the
    lean of the motor axis, for commands offsets_deg off the rolling direction."""
    leans = np.linspace(-60, 60, 481) if leans_deg is None else np.asarray(leans_deg, float)
    theta = np.zeros((len(offsets_deg), len(leans)))
    reach = np.zeros_like(theta)
    for i, offset in enumerate(offsets_deg):
        for j, lean in enumerate(leans):
            e = projection_example(lean, offset, offset_m=1.0)
            theta[i, j] = math.remainder(e["theta"], 2 * math.pi)
            reach[i, j] = e["lambda_m"]
    return {"lean_deg": leans, "offsets_deg": tuple(offsets_deg), "theta": theta,
            "reach": reach}


def gae_example() -> dict:
    """train.compute_gae on one robot, five steps: cut off by the time limit after step 1 (its
    value bootstrapped), terminated at step 4 (nothing after it)."""
    import train
    col = np.array
    rewards = col([[1.0], [1.0], [1.0], [1.0], [1.0]])
    values = col([[4.0], [5.0], [3.0], [2.0], [1.0]])
    next_values = col([[5.0], [6.0], [2.0], [1.0], [7.0]])  # step 1: V(cut-off state) = 6
    terminated = col([[0.0], [0.0], [0.0], [0.0], [1.0]])
    truncated = col([[0.0], [1.0], [0.0], [0.0], [0.0]])
    gamma, lam = 0.9, 0.5
    advantages, returns = train.compute_gae(rewards, values, next_values, terminated, truncated,
                                            gamma, lam)
    return {"gamma": gamma, "lambda": lam, "rewards": rewards[:, 0], "values": values[:, 0],
            "next_values": next_values[:, 0], "terminated": terminated[:, 0],
            "truncated": truncated[:, 0], "advantages": advantages[:, 0],
            "returns": returns[:, 0]}


def input_grid(scale=1 / 127.5, zero_point=-1) -> dict:
    """deploy.quantize on [-1.1, 1.1]: the int8 input's values and its rounding error."""
    import deploy
    x = np.linspace(-1.1, 1.1, 4401).astype(np.float32)
    q = deploy.quantize(x, scale, zero_point)
    back = (q.astype(np.float64) - zero_point) * scale
    inside = np.abs(x) <= 1.0
    return {"x": x, "q": q, "dequantised": back, "scale": scale, "zero_point": zero_point,
            "lowest": (-128 - zero_point) * scale, "highest": (127 - zero_point) * scale,
            "max_error_inside": float(np.abs(back - x)[inside].max())}


def equalisation(episodes=4, seed=20_000, alpha=0.5) -> dict:
    """The shipped actor's hidden layers on closed-loop observations (deploy.rollout_observations,
    the calibration set of deploy.main), before and after deploy.equalize: each neuron's largest
    activation over its layer's largest, the share of the layer's int8 range the neuron can use."""
    import agent
    import deploy
    policy = agent.load_policy()
    obs = deploy.rollout_observations(policy, episodes=episodes, seed=seed).astype(np.float64)
    linears = [m for m in policy.model.actor if isinstance(m, agent.nn.Linear)]
    weights = [m.weight.detach().numpy().T.astype(np.float64) for m in linears]        # (in, out)
    biases = [m.bias.detach().numpy().astype(np.float64) for m in linears]
    eq_weights, eq_biases = deploy.equalize(weights, biases, obs, alpha)

    def forward(ws, bs):
        x, shares = obs, []
        for k, (w, b) in enumerate(zip(ws, bs)):
            x = x @ w + b
            if k < len(ws) - 1:
                x = np.maximum(x, 0.0)
                ranges = x.max(axis=0)
                shares.append(ranges / ranges.max())
        return x, shares

    out, before = forward(weights, biases)
    eq_out, after = forward(eq_weights, eq_biases)
    return {"samples": len(obs), "alpha": alpha, "before": before, "after": after,
            "function_change": float(np.abs(out - eq_out).max()),
            "median_before": [float(np.median(s[s > 0])) for s in before],
            "median_after": [float(np.median(s[s > 0])) for s in after],
            "dead": [int((s == 0).sum()) for s in before]}


def teacher_curves(ramps_rad=(0.0, 0.25, 0.5)) -> dict:
    """recipe.teacher_actions over the angle error e = theta - q, for a few teacher ramps."""
    import recipe
    errors = np.linspace(-math.pi, math.pi, 2001)[1:-1]
    obs = np.zeros((len(errors), robot.OBS_SIZE), np.float32)
    col = robot.OBS_INDEX
    obs[:, col["cos_motor_angle"]] = 1.0                                        # q = 0
    obs[:, col["sin_projection_angle"]], obs[:, col["cos_projection_angle"]] = (
        np.sin(errors), np.cos(errors))                                          # theta = e
    return {"error_rad": errors,
            "actions": {ramp: recipe.teacher_actions(obs, ramp)[:, 0] for ramp in ramps_rad}}


def _arrow3(ax, start, vector, color, label, offset=1.12, **kw):
    ax.quiver(*start, *vector, color=color, arrow_length_ratio=0.12, lw=2, **kw)
    tip = np.asarray(start) + offset * np.asarray(vector)
    ax.text(*tip, label, color=color, fontsize=10, ha="center", va="center")


def plot_projection_geometry(e: dict):
    """3-D view and top view of the worked example: frame, pendulum circle, p, proj_G(p), d."""
    import matplotlib.pyplot as plt
    r = e["offset_m"] * 1000                                                   # mm
    u, v, w, d = e["u"], e["v"], e["w"], e["command"]
    p = e["pendulum_m"] * 1000
    centre = np.array([0.0, 0.0, 70.0])                         # the centroid above the ground
    q = np.linspace(0, 2 * math.pi, 200)
    circle = centre + r * (np.outer(np.cos(q), u) + np.outer(np.sin(q), v))   # (200, 3)
    fig = plt.figure(figsize=(12, 5.6))
    ax = fig.add_subplot(1, 2, 1, projection="3d")
    ax.plot(circle[:, 0], circle[:, 1], circle[:, 2], color="grey", lw=1,
            label="pendulum circle (radius 44 mm, about w)")
    ax.plot(circle[:, 0], circle[:, 1], 0 * circle[:, 2], color="grey", lw=1, ls=":",
            label="its shadow on the ground G")
    for vector, color, name in ((u, "tab:red", "u"), (v, "tab:green", "v"),
                                (w, "tab:blue", "w (motor axis)")):
        _arrow3(ax, centre, 55 * vector, color, name)
    ax.quiver(*centre, *p, color="black", lw=2.5, arrow_length_ratio=0.15)
    ax.text(*(centre + 1.25 * p), "p", fontsize=11)
    tip = centre + p
    ax.plot([tip[0], tip[0]], [tip[1], tip[1]], [tip[2], 0], color="black", ls="--", lw=0.8)
    ax.plot([centre[0]] * 2, [centre[1]] * 2, [centre[2], 0], color="black", ls="--", lw=0.8)
    ax.quiver(centre[0], centre[1], 0, p[0], p[1], 0, color="tab:purple", lw=2.5,
              arrow_length_ratio=0.15)
    ax.text(centre[0] + p[0] + 4, centre[1] + p[1] - 45, 0,
            r"proj$_G$(p) = $\lambda$d", color="tab:purple", fontsize=10)
    ax.quiver(0, 0, 0, 80 * d[0], 80 * d[1], 0, color="tab:orange", lw=1,
              arrow_length_ratio=0.08)
    ax.text(88 * d[0], 88 * d[1], 0, "d", color="tab:orange", fontsize=11)
    arc = np.linspace(0, e["theta"], 40)
    arc_points = centre + 0.45 * r * (np.outer(np.cos(arc), u) + np.outer(np.sin(arc), v))
    ax.plot(arc_points[:, 0], arc_points[:, 1], arc_points[:, 2], color="black", lw=1)
    mid = arc_points[len(arc) // 2]
    ax.text(*(mid + np.array([0, -4, 6])), r"$\theta$", fontsize=12)
    ax.set_xlim(-60, 60)
    ax.set_ylim(-60, 60)
    ax.set_zlim(0, 120)
    ax.set_box_aspect((1, 1, 1))
    ax.set_xlabel("world x (mm)")
    ax.set_ylabel("world y (mm)")
    ax.set_zlabel("height (mm)")
    ax.view_init(elev=22, azim=-62)
    ax.legend(loc="upper left", fontsize=8)
    ax.set_title(f"motor axis {e['lean_deg']:.0f} deg above horizontal, d {e['command_deg']:.0f} "
                 f"deg off the rolling direction x:\ntheta = {math.degrees(e['theta']):.2f} deg "
                 f"from u, lambda = {e['lambda_m'] * 1000:.1f} mm", fontsize=10)

    top = fig.add_subplot(1, 2, 2)
    top.plot(circle[:, 0], circle[:, 1], color="grey", lw=1, ls=":",
             label="shadow of the pendulum circle")
    for k, angle in enumerate(np.radians(np.arange(0, 360, 30))):
        point = r * (math.cos(angle) * u + math.sin(angle) * v)
        top.plot(point[0], point[1], "o", color="grey", ms=3)
        if k in (0, 6, 9):
            outward = point[:2] / np.linalg.norm(point[:2])
            top.annotate(f"q = {k * 30}", point[:2], xytext=18 * outward,
                         textcoords="offset points", fontsize=7, color="grey", ha="center",
                         va="center")
    top.annotate("", xy=70 * d, xytext=(0, 0),
                 arrowprops={"arrowstyle": "->", "color": "tab:orange", "lw": 1})
    top.text(72 * d[0], 72 * d[1], "d", color="tab:orange", fontsize=11)
    top.annotate("", xy=p[:2], xytext=(0, 0),
                 arrowprops={"arrowstyle": "->", "color": "tab:purple", "lw": 2.5})
    top.text(p[0] + 3, p[1] - 3, r"proj$_G$(p) at q = $\theta$", color="tab:purple", fontsize=9,
             va="top")
    top.plot([0, -p[0]], [0, -p[1]], color="tab:purple", ls="--", lw=1)
    top.text(-p[0] - 2, -p[1] - 3, r"at q = $\theta + \pi$: $\lambda$ < 0", color="tab:purple",
             fontsize=9, ha="right", va="top")
    for vector, color, name, side in ((u, "tab:red", "u", "below"), (v, "tab:green", "v", "left"),
                                      (w, "tab:blue", "w", "right")):
        tip = 30 * vector[:2]
        top.annotate("", xy=tip, xytext=(0, 0),
                     arrowprops={"arrowstyle": "->", "color": color, "lw": 1.2, "alpha": 0.8})
        place = {"below": (tip[0], tip[1] - 4, "right", "top"),
                 "left": (tip[0] - 2, tip[1], "right", "center"),
                 "right": (tip[0] + 2, tip[1], "left", "center")}[side]
        top.text(place[0], place[1], f"{name} from above", color=color, fontsize=8,
                 ha=place[2], va=place[3])
    top.set_aspect("equal")
    top.set_xlim(-60, 60)
    top.set_ylim(-60, 60)
    top.set_xlabel("world x (mm)")
    top.set_ylabel("world y (mm)")
    top.grid(alpha=0.3)
    top.legend(loc="lower left", fontsize=8)
    top.set_title("seen from above: of the two angles whose shadow lies on the line of d,\n"
                  r"eq. (2) takes the one with $\lambda$ > 0", fontsize=10)
    fig.tight_layout()
    return fig


def plot_singularity(sweep: dict):
    import matplotlib.pyplot as plt
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(12, 4.4))
    leans = sweep["lean_deg"]
    for offset, theta, reach in zip(sweep["offsets_deg"], sweep["theta"], sweep["reach"]):
        label = (f"d {offset:.0f} deg off the rolling direction" if offset < 90
                 else "d along the motor axis (90 deg)")
        # no line across a jump of theta
        jumps = np.abs(np.diff(theta)) > math.pi / 2
        shown = np.degrees(theta)
        shown = np.insert(shown, np.flatnonzero(jumps) + 1, np.nan)
        x = np.insert(leans, np.flatnonzero(jumps) + 1, np.nan)
        line, = ax1.plot(x, shown, label=label)
        ax2.plot(leans, reach, color=line.get_color(), label=label)
    level = int(np.argmin(np.abs(leans)))
    if abs(leans[level]) < 1e-9 and 0.0 in sweep["offsets_deg"]:
        row = sweep["offsets_deg"].index(0.0)
        ax1.plot(0, math.degrees(sweep["theta"][row, level]), "kx", ms=9, mew=2)
        ax1.annotate("w$_z$ = 0 and d along the rolling direction:\natan2(0, 0), "
                     "decided by rounding", (0, math.degrees(sweep["theta"][row, level])),
                     xytext=(-58, 40), fontsize=8, arrowprops={"arrowstyle": "->", "lw": 0.8})
    for ax in (ax1, ax2):
        ax.axvline(0, color="black", lw=0.8, ls=":")
        ax.set_xlabel("motor axis above horizontal (deg); w$_z$ = sin of it")
        ax.grid(alpha=0.3)
    ax1.set_ylabel(r"$\theta$ from robot.projection_angle (deg, wrapped)")
    ax1.set_yticks(range(-180, 181, 90))
    ax1.set_title(r"$\theta$, the angle eq. (2) asks for, jumps by 180 deg where w$_z$ "
                  "changes sign", fontsize=10)
    ax2.set_ylabel(r"$\lambda$ / r: share of the pendulum's reach along d")
    ax2.set_ylim(-0.05, 1.1)
    ax2.set_title("how far eq. (1) can move the centre of mass towards d", fontsize=10)
    ax2.legend(fontsize=8, loc="lower right")
    fig.suptitle("robot lying on its side, rolling direction x, motor axis tilted about x; at "
                 "w$_z$ = 0 with d along the rolling direction, eq. (2) is atan2(0, 0)",
                 fontsize=10)
    fig.tight_layout()
    return fig


def plot_body_frame(q_deg=60.0):
    """The shell with u, v, w and the pendulum at motor angle q, and the u-v plane seen from +w."""
    import matplotlib.pyplot as plt
    params, prm = shell.ShellParams(n_around=48, n_rings=12), robot.RockParams()
    mesh = shell.make_shell(params)
    vertices = mesh.vertices * 1000
    q = math.radians(q_deg)
    bob = prm.pendulum_offset_m * 1000 * np.array([math.cos(q), math.sin(q), 0.0])
    fig = plt.figure(figsize=(12, 5.8))
    ax = fig.add_subplot(1, 2, 1, projection="3d")
    ax.plot_trisurf(vertices[:, 0], vertices[:, 1], vertices[:, 2], triangles=mesh.faces,
                    color="tab:orange", alpha=0.12, linewidth=0.2, edgecolor=(0.6, 0.4, 0.2, 0.3))
    for vector, color, name in (((1, 0, 0), "tab:red", "u = x"), ((0, 1, 0), "tab:green", "v = y"),
                                ((0, 0, 1), "tab:blue", "w = z (motor axis)")):
        _arrow3(ax, (0, 0, 0), 110 * np.array(vector), color, name, offset=1.15)
    ax.plot([0, 0], [0, 0], [-95, 95], color="tab:blue", lw=0.8, ls="--")
    ax.plot([0, bob[0]], [0, bob[1]], [0, 0], color="black", lw=3)
    ax.scatter(*bob, s=120, color="black")
    ax.text(bob[0] + 6, bob[1] + 6, 6, f"pendulum, q = {q_deg:.0f} deg", fontsize=9)
    ax.text(60, -20, 78, "upper half:\nbulge towards +u", fontsize=8, color="sienna")
    ax.text(-80, 0, -85, "lower half: bulge towards -u", fontsize=8, color="sienna")
    ax.set_box_aspect(np.ptp(vertices, axis=0))
    ax.set_xlabel("u (mm)")
    ax.set_ylabel("v (mm)")
    ax.set_zlabel("w (mm)")
    ax.view_init(elev=18, azim=-55)
    ax.set_title("body frame: origin at the shell's centre, in the seam plane", fontsize=10)

    top = fig.add_subplot(1, 2, 2)
    psi = np.linspace(0, 2 * math.pi, 361)
    for phi, style, name in ((math.pi / 4, "-", "upper half, 45 deg from the +w pole"),
                             (3 * math.pi / 4, "--", "lower half, 45 deg from the -w pole")):
        ring = shell.surface_point(params, np.full_like(psi, phi), psi) * 1000
        top.plot(ring[:, 0], ring[:, 1], ls=style, color="sienna", lw=1.2, label=name)
    seam = shell.surface_point(params, np.full_like(psi, math.pi / 2), psi) * 1000
    top.plot(seam[:, 0], seam[:, 1], color="grey", lw=0.8, label="seam (no bulge, no dent)")
    top.annotate("", xy=(95, 0), xytext=(0, 0),
                 arrowprops={"arrowstyle": "->", "color": "tab:red", "lw": 1.5})
    top.text(97, -4, "u", color="tab:red", fontsize=11)
    top.annotate("", xy=(0, 95), xytext=(0, 0),
                 arrowprops={"arrowstyle": "->", "color": "tab:green", "lw": 1.5})
    top.text(-4, 99, "v", color="tab:green", fontsize=11)
    top.plot(0, 0, "o", color="tab:blue", ms=8, mfc="white", mew=2)
    top.plot(0, 0, ".", color="tab:blue", ms=4)
    top.text(3, -10, "w out of the page", color="tab:blue", fontsize=8)
    top.plot([0, bob[0]], [0, bob[1]], color="black", lw=3)
    top.plot(*bob[:2], "o", color="black", ms=11)
    arc = np.linspace(0, q, 30)
    top.plot(20 * np.cos(arc), 20 * np.sin(arc), color="black", lw=1)
    top.text(24 * math.cos(q / 2), 24 * math.sin(q / 2), "q", fontsize=11)
    top.text(bob[0] + 5, bob[1] + 3, f"{prm.pendulum_offset_m * 1000:.0f} mm from the axis",
             fontsize=8)
    spin = np.linspace(math.radians(200), math.radians(320), 40)
    top.plot(88 * np.cos(spin), 88 * np.sin(spin), color="tab:blue", lw=1.2)
    top.annotate("", xy=(88 * math.cos(spin[-1]), 88 * math.sin(spin[-1])),
                 xytext=(88 * math.cos(spin[-3]), 88 * math.sin(spin[-3])),
                 arrowprops={"arrowstyle": "->", "color": "tab:blue", "lw": 1.2})
    scales = dict(robot.OBS_SPEC)
    top.text(-100, -104, f"gyro_w_rad_s: the rate about w (x 1/{1 / scales['gyro_w_rad_s']:.0f}"
             "), positive counter-clockwise here", color="tab:blue", fontsize=8)
    top.text(-100, -115, "gyro_u_rad_s, gyro_v_rad_s: the rates about u and v "
             f"(x 1/{1 / scales['gyro_u_rad_s']:.0f})", color="black", fontsize=8)
    top.set_aspect("equal")
    top.set_xlim(-110, 125)
    top.set_ylim(-122, 125)
    top.set_xlabel("u (mm)")
    top.set_ylabel("v (mm)")
    top.grid(alpha=0.3)
    top.legend(loc="upper right", fontsize=7)
    top.set_title("seen from +w: the motor angle q is the pendulum's angle from u about w;\n"
                  "it points along cos(q) u + sin(q) v", fontsize=10)
    fig.tight_layout()
    return fig


def plot_ppo(gamma, lam, clip, desired_kl, period_s):
    """The clipped surrogate per sample, GAE's weights on future TD residuals, the KL rule."""
    import matplotlib.pyplot as plt
    fig, (ax1, ax2, ax3) = plt.subplots(1, 3, figsize=(14, 4.2))
    ratio = np.linspace(0.0, 2.0, 401)
    for advantage, color in ((1.0, "tab:blue"), (-1.0, "tab:red")):
        objective = np.minimum(ratio * advantage, np.clip(ratio, 1 - clip, 1 + clip) * advantage)
        ax1.plot(ratio, objective, color=color, lw=2, label=f"A = {advantage:+.0f}")
        ax1.plot(ratio, ratio * advantage, color=color, lw=0.8, ls=":")
    for edge in (1 - clip, 1 + clip):
        ax1.axvline(edge, color="grey", lw=0.8, ls="--")
    ax1.set_xlabel(r"ratio r = $\pi_{new}$(a|s) / $\pi_{old}$(a|s)")
    ax1.set_ylabel("min(r A, clip(r, 1-e, 1+e) A)")
    ax1.set_title(f"clipped surrogate, e = {clip}: flat where a step\nwould help further "
                  "(dotted: unclipped r A)", fontsize=10)
    ax1.legend(fontsize=8)
    ax1.grid(alpha=0.3)

    steps = np.arange(0, 120)
    for value, style in ((0.0, "-"), (lam, "-"), (0.97, "--"), (1.0, ":")):
        weight = (gamma * value) ** steps
        horizon = 1 / (1 - gamma * value) if gamma * value < 1 else math.inf
        ax2.plot(steps * period_s, weight, ls=style, lw=2 if value == lam else 1.2,
                 label=f"lambda = {value:g}: 1/(1 - gamma lambda) = {horizon:.1f} steps")
    ax2.set_xlabel(f"time ahead (s; one step = {period_s * 1000:.0f} ms)")
    ax2.set_ylabel(r"weight (gamma lambda)$^k$ of $\delta_{t+k}$ in A$_t$")
    ax2.set_title(f"GAE, gamma = {gamma}: the weight of each future TD residual\n(thick: "
                  f"train.py's default lambda = {lam})", fontsize=10)
    ax2.legend(fontsize=7, loc="center right", bbox_to_anchor=(1.0, 0.32))
    ax2.grid(alpha=0.3)

    kl = np.logspace(-4, -0.5, 400)
    factor = np.where(kl > 2 * desired_kl, 1 / 1.5, np.where(kl < desired_kl / 2, 1.5, 1.0))
    ax3.semilogx(kl, factor, lw=2, color="black")
    ax3.axvline(desired_kl, color="tab:green", ls="--", lw=1, label=f"desired_kl = {desired_kl}")
    ax3.axvspan(desired_kl / 2, 2 * desired_kl, color="tab:green", alpha=0.1,
                label="lr kept")
    ax3.set_yticks([1 / 1.5, 1.0, 1.5])
    ax3.set_yticklabels(["1/1.5", "1", "1.5"])
    ax3.set_xlabel("KL(old policy || new policy) on the minibatch")
    ax3.set_ylabel("learning rate multiplied by")
    ax3.set_title("KL-adaptive learning rate (train.update),\nkept within [1e-5, 1e-2]",
                  fontsize=10)
    ax3.legend(fontsize=8)
    ax3.grid(alpha=0.3)
    fig.tight_layout()
    return fig


def plot_teacher(curves: dict):
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(7, 3.8))
    for ramp, actions in curves["actions"].items():
        label = "no ramp: the controller's jump" if ramp == 0 else f"teacher_ramp_rad = {ramp}"
        ax.plot(np.degrees(curves["error_rad"]), actions, lw=2 if ramp == 0 else 1.4,
                label=label, ls="-" if ramp == 0 else "--")
    ax.set_xlabel(r"angle error e = wrap($\theta$ - q) (deg)")
    ax.set_ylabel("teacher action (target velocity / 21 rad/s)")
    ax.set_xticks(range(-180, 181, 45))
    ax.set_title("recipe.teacher_actions: the projection controller as a teacher "
                 f"(kp = {robot.ProjectionController().kp:g} (rad/s)/rad)", fontsize=10)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    return fig


def plot_int8_input(grid: dict):
    import matplotlib.pyplot as plt
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(12, 3.8))
    x, back = grid["x"], grid["dequantised"]
    near = np.abs(x - 0.5) < 0.03
    ax1.step(x[near], back[near], where="mid", color="tab:blue", label="(q - z) s")
    ax1.plot(x[near], x[near], color="grey", lw=0.8, ls=":", label="x")
    ax1.set_xlabel("observation value x")
    ax1.set_ylabel("what the int8 model reads")
    ax1.set_title(f"near x = 0.5: steps of s = 1/{1 / grid['scale']:.1f} = {grid['scale']:.5f}",
                  fontsize=10)
    ax1.legend(fontsize=8)
    ax1.grid(alpha=0.3)
    ax2.plot(x, back - x, color="tab:blue", lw=0.6)
    ax2.axvspan(-1, 1, color="tab:green", alpha=0.08, label="the clipped observation's range")
    for edge in (grid["lowest"], grid["highest"]):
        ax2.axvline(edge, color="tab:red", lw=0.8, ls="--")
    ax2.text(grid["highest"] - 0.02, -0.06, f"q = 127 reads\n{grid['highest']:.4f}",
             color="tab:red", fontsize=8, ha="right")
    ax2.text(grid["lowest"] + 0.02, -0.06, f"q = -128 reads\n{grid['lowest']:.4f}",
             color="tab:red", fontsize=8)
    ax2.set_ylim(-0.11, 0.11)
    ax2.set_xlabel("observation value x")
    ax2.set_ylabel("rounding error (q - z) s - x")
    ax2.set_title(f"deploy.quantize, zero point z = {grid['zero_point']}: error at most "
                  f"{grid['max_error_inside']:.4f} inside [-1, 1]", fontsize=10)
    ax2.legend(fontsize=8, loc="upper center")
    ax2.grid(alpha=0.3)
    fig.tight_layout()
    return fig


def plot_equalisation(eq: dict):
    import matplotlib.pyplot as plt
    layers = len(eq["before"])
    fig, axes = plt.subplots(1, layers, figsize=(4.3 * layers, 3.8), sharey=True)
    for k, ax in enumerate(np.atleast_1d(axes)):
        before, after = np.sort(eq["before"][k])[::-1], np.sort(eq["after"][k])[::-1]
        ax.plot(before, label=f"trained (median {eq['median_before'][k]:.2f})", color="tab:red")
        ax.plot(after, label=f"equalised (median {eq['median_after'][k]:.2f})", color="tab:blue")
        ax.set_yscale("log")
        ax.set_ylim(1e-3, 1.5)
        ax.set_xlabel(f"neurons of hidden layer {k + 1}, largest range first")
        ax.set_title(f"layer {k + 1}: {len(before)} neurons, {eq['dead'][k]} never active",
                     fontsize=10)
        ax.legend(fontsize=8, loc="lower left")
        ax.grid(alpha=0.3, which="both")
    np.atleast_1d(axes)[0].set_ylabel("neuron's largest activation / layer's")
    fig.suptitle(f"deploy.equalize (alpha = {eq['alpha']}) on the shipped policy, "
                 f"{eq['samples']} calibration observations: each layer's output shares one int8 "
                 f"scale; the float function moves by {eq['function_change']:.1e}", fontsize=10)
    fig.tight_layout()
    return fig


def run(out_dir=None, calibration_episodes=4) -> dict:
    """Draws every figure into out_dir (default runs/concept_figures) and returns the numbers the
    pages quote, the figures and their paths. calibration_episodes: rollouts for the equalisation
    figure (deploy.main calibrates on 4)."""
    import train
    config, prm = train.TrainConfig(), robot.RockParams()
    numbers = {"projection": projection_example(), "sweep": singularity_sweep(),
               "gae": gae_example(), "int8_input": input_grid(),
               "equalisation": equalisation(episodes=calibration_episodes),
               "teacher": teacher_curves()}
    figures = {
        "projection_geometry.png": plot_projection_geometry(numbers["projection"]),
        "projection_singularity.png": plot_singularity(numbers["sweep"]),
        "body_frame.png": plot_body_frame(),
        "ppo_clip_gae.png": plot_ppo(config.gamma, config.gae_lambda, config.clip,
                                     config.desired_kl, prm.control_period_s),
        "teacher_ramp.png": plot_teacher(numbers["teacher"]),
        "int8_input.png": plot_int8_input(numbers["int8_input"]),
        "equalisation.png": plot_equalisation(numbers["equalisation"]),
    }
    paths = {name: examples.save(fig, out_dir, "concept_figures", name)
             for name, fig in figures.items()}
    return {**numbers, "figures": figures, "paths": paths}


def report(result: dict) -> str:
    """The numbers the pages quote, as text."""
    e, g, grid, eq = result["projection"], result["gae"], result["int8_input"], \
        result["equalisation"]

    def vec(values):
        return "(" + ", ".join(f"{x:+.4f}" for x in values) + ")"
    lines = [
        f"projection, lean {e['lean_deg']} deg, command {e['command_deg']} deg: u {vec(e['u'])}, "
        f"v {vec(e['v'])}, w {vec(e['w'])}, d {vec(e['command'])}",
        f"  eq. (2) arguments {e['a']:.4f}, {e['b']:.4f}; theta {math.degrees(e['theta']):.4f} "
        f"deg (robot.projection_angle), {math.degrees(e['theta_eq2']):.4f} deg (written out)",
        f"  p {vec(e['pendulum_m'] * 1000)} mm, proj_G(p) {vec(e['ground_m'] * 1000)} mm, "
        f"lambda {e['lambda_m'] * 1000:.2f} mm (closed form {e['lambda_closed_m'] * 1000:.2f})",
        f"GAE, gamma {g['gamma']}, lambda {g['lambda']}: advantages {vec(g['advantages'])}, "
        f"returns {vec(g['returns'])}",
        f"int8 input: scale {grid['scale']:.6f}, zero point {grid['zero_point']}, range "
        f"{grid['lowest']:.4f} .. {grid['highest']:.4f}, max error in [-1, 1] "
        f"{grid['max_error_inside']:.5f}",
        f"equalisation on {eq['samples']} observations: median share before "
        f"{[round(m, 3) for m in eq['median_before']]}, after "
        f"{[round(m, 3) for m in eq['median_after']]}, never active {eq['dead']}, float function "
        f"change {eq['function_change']:.2e}",
    ]
    return "\n".join(lines)


if __name__ == "__main__":
    args = examples.cli(__doc__, seed=False).parse_args()
    examples.script_backend()
    docs = os.path.join(examples.DOCS, "concepts")
    result = run(out_dir=docs if args.docs else args.out_dir)
    print(report(result))
    print("wrote", ", ".join(result["paths"].values()))
