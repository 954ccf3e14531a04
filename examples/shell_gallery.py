"""A sphere, the default ROCK shell and an exaggerated one, side by side, with their rolling
profiles.

    python examples/shell_gallery.py      # prints the figures, writes runs/shell_gallery/*.png
"""

if __name__ == "__main__":  # a run starts here: pin the CPU kernels before numpy and torch load
    import cpu; cpu.pin()  # noqa: E702
import numpy as np

import examples
import shell

SHELLS = {
    "sphere": shell.ShellParams(half_length_m=0.0675, bulge=0.0, dent=0.0),
    "default (ROCK)": shell.ShellParams(),
    "exaggerated": shell.ShellParams(bulge=0.3, dent=0.3),
}


def hull_departure(mesh: shell.Mesh, n_directions: int = 4000) -> np.ndarray:
    """Per-vertex distance (m) from the mesh to the surface of its convex hull (0 where the hull
    touches).

    For a point x inside a convex body, the distance to its boundary is min over unit n of h(n) -
    n.x, where h(n) = max_v n.v is the support function; we take the min over a Fibonacci sphere
    plus the vertex normals."""
    k = np.arange(n_directions) + 0.5
    polar, azimuth = np.arccos(1 - 2 * k / n_directions), np.pi * (1 + 5 ** 0.5) * k
    sphere = np.stack([np.sin(polar) * np.cos(azimuth), np.sin(polar) * np.sin(azimuth),
                       np.cos(polar)], 1)
    directions = np.concatenate([sphere, shell.vertex_normals(mesh)])                    # (D, 3)
    support = (mesh.vertices @ directions.T).max(0)                                # (D,)
    gaps = np.empty(len(mesh.vertices))
    for start in range(0, len(mesh.vertices), 512):
        block = mesh.vertices[start:start + 512] @ directions.T                    # (B, D)
        gaps[start:start + 512] = (support[None] - block).min(1)
    return np.maximum(gaps, 0.0)


def plot_shell(
    mesh: shell.Mesh, profile: dict | None = None, title: str = "", fig=None, column=(1, 1)
):
    """A 3-D view of the mesh and, below it, its rolling profile (tilt and centroid height over
    one turn).
    column=(k, n) puts this shell in column k of n, so a gallery shares one figure."""
    import matplotlib.pyplot as plt
    k, n = column
    fig = fig or plt.figure(figsize=(4 * n, 7))
    ax = fig.add_subplot(2, n, k, projection="3d")
    v = mesh.vertices * 1000
    ax.plot_trisurf(v[:, 0], v[:, 1], v[:, 2], triangles=mesh.faces, color="tab:orange", shade=True,
                    linewidth=0, antialiased=False)
    ax.view_init(elev=15, azim=-60)
    ax.set_box_aspect(np.ptp(v, axis=0))
    ax.set_xlabel("u = x (mm)")
    ax.set_ylabel("v = y (mm)")
    ax.set_zlabel("w = z, motor axis (mm)")
    ax.set_title(title)
    if profile is not None:
        ax2 = fig.add_subplot(2, n, n + k)
        ax2.plot(profile["roll_deg"], profile["tilt_deg"], label="motor-axis tilt (deg)")
        ax2.plot(
            profile["roll_deg"],
            profile["centroid_height_m"] * 1000 - 60,
            label="centroid height - 60 (mm)",
        )
        ax2.axhline(0, color="k", lw=0.5)
        ax2.set_xlabel("roll about the motor axis (deg)")
        ax2.legend(loc="lower left", fontsize=8)
    fig.tight_layout()
    return fig


def run(plot=True, out_dir=None, resolution=None) -> dict:
    """Builds each shell, measures it, and (plot=True) saves shell_gallery.png. Returns the
    figures, the meshes, profiles and (plot) the figure and its path."""
    results = {}
    fig = None
    if plot:
        import matplotlib.pyplot as plt
        fig = plt.figure(figsize=(13, 8))
    for k, (name, params) in enumerate(SHELLS.items()):
        if resolution:
            params = shell.ShellParams(
                **{**params.__dict__, "n_around": resolution[0], "n_rings": resolution[1]}
            )
        mesh = shell.make_shell(params)
        profile = shell.rolling_profile(mesh, n=90)
        props = shell.mass_properties(mesh, mass_kg=0.172, thickness_m=params.wall_m)
        results[name] = {"mesh": mesh, "profile": profile,
            "tilt_min_deg": float(profile["tilt_deg"].min()),
            "tilt_max_deg": float(profile["tilt_deg"].max()),
            "centroid_height_span_mm": float(np.ptp(profile["centroid_height_m"]) * 1000),
            "hull_departure_max_mm": float(hull_departure(mesh).max() * 1000),
            "wall_inertia_diag_kg_m2": np.diag(props["inertia_kg_m2"]).round(7).tolist(),
        }
        print(
            f"{name:>15}: tilt {results[name]['tilt_min_deg']:+6.1f} .. "
            f"{results[name]['tilt_max_deg']:+6.1f} deg, "
            f"centroid height span {results[name]['centroid_height_span_mm']:.2f} mm, "
            f"hull departs by up to {results[name]['hull_departure_max_mm']:.2f} mm"
        )
        if name == "sphere":
            solid = shell.mass_properties(mesh, mass_kg=1.0)
            radius = params.radius_m
            results[name]["volume_error"] = float(
                solid["volume_m3"] / (4 / 3 * np.pi * radius**3) - 1
            )
            results[name]["inertia_error"] = float(
                solid["inertia_kg_m2"][0, 0] / (0.4 * radius**2) - 1
            )
            print(
                f"{name:>15}: mesh volume error {results[name]['volume_error']:+.2%}, "
                f"inertia error {results[name]['inertia_error']:+.2%} against the analytic sphere"
            )
        if plot:
            plot_shell(mesh, profile, title=name, fig=fig, column=(k + 1, len(SHELLS)))
    if plot:
        results["figure"] = fig
        results["plot"] = examples.save(fig, out_dir, "shell_gallery", "shell_gallery.png")
        print("saved", results["plot"])
    return results


if __name__ == "__main__":
    args = examples.cli(__doc__, seed=False).parse_args()
    examples.script_backend()
    run(out_dir=examples.DOCS if args.docs else args.out_dir)
