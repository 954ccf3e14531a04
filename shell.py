"""The uneven shell of ROCK as a triangle mesh: shape, mass properties, hull, rolling profile.

    python -c "import shell; print(shell.rolling_profile(shell.make_shell())['tilt_deg'].max())"

Body frame (all modules): origin at the shell centre, on the motor axis, in the seam plane; z is the
motor axis w (paper Fig. 3), z > 0 the "upper" half; x is u, toward its bulge; y = z cross x is v.
Shape (paper section II-A-1): two identical hemispheres at a rotational offset, each with a bulge
and a dent; ellipsoid points at polar angle phi, azimuth psi scale radially by 1 + s(phi) a(psi):
  s(phi) = sin^2(2 phi)   vanishes with its slope at pole and seam: the halves meet smoothly;
  a(psi) = bulge (1 + cos psi)/2 - dent (1 - cos psi)/2   is +bulge on the +x side, -dent on the -x.
The lower hemisphere uses a(psi - offset): the upper turned 180 deg about x, then `offset` about z.
"""
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ShellParams:
    radius_m: float = 0.0675
    """Equatorial radius (across the motor axis). The robot is about 135 mm across."""
    half_length_m: float = 0.075
    """Half-length along the motor axis (pole to seam). The robot is about 150 mm long."""
    bulge: float = 0.15
    """Bulge amplitude as a fraction of the local radius, 0..1."""
    dent: float = 0.15
    """Dent depth as a fraction of the local radius, 0..0.9 (1 would pinch it to the centre)."""
    offset_deg: float = 180.0
    """Rotational offset of the lower hemisphere's pattern about the motor axis (paper: 180 deg)."""
    n_around: int = 64
    """Mesh segments around the motor axis (even, >= 8)."""
    n_rings: int = 24
    """Mesh bands from a pole to the seam, per hemisphere (>= 3)."""
    wall_m: float = 0.002
    """Wall thickness of the printed half-shells, > 0 and below a quarter of the radius."""


@dataclass
class Mesh:
    vertices: np.ndarray
    """(N, 3) float, metres, body frame."""
    faces: np.ndarray
    """(M, 3) int, counter-clockwise seen from outside (normals point out)."""


def check_ranges(owner, ranges: dict) -> None:
    """ValueError naming owner's first field outside [low, high]; NaN, bools, non-numbers fail."""
    for name, (low, high) in ranges.items():
        value = getattr(owner, name)
        number = isinstance(value, (int, float, np.integer, np.floating))
        if not (number and not isinstance(value, bool) and low <= value <= high):
            raise ValueError(f"{type(owner).__name__}.{name} = {value!r} is outside the allowed "
                             f"range [{low}, {high}]")


def validate(params: ShellParams) -> None:
    """Raise ValueError naming the first bad parameter, its value and the allowed range."""
    check_ranges(params, {"radius_m": (0.005, 2.0), "half_length_m": (0.005, 2.0),
                          "bulge": (0.0, 1.0), "dent": (0.0, 0.9), "offset_deg": (-360.0, 360.0)})
    for name, low, high in (("n_around", 8, 1024), ("n_rings", 3, 512)):
        value = getattr(params, name)
        integer = isinstance(value, (int, np.integer)) and not isinstance(value, bool)
        if not (integer and low <= value <= high):
            raise ValueError(f"ShellParams.{name} = {value!r} must be an integer in "
                             f"[{low}, {high}]")
    if params.n_around % 2:
        raise ValueError(f"ShellParams.n_around = {params.n_around} must be even (allowed: even "
                         "integers in [8, 1024])")
    thin = 0.25 * min(params.radius_m, params.half_length_m) * (1 - params.dent)
    check_ranges(params, {"wall_m": (1e-5, thin)})


def surface_point(params: ShellParams, phi, psi, inset_m=0.0):
    """Shell surface points at polar angle phi (0 = +z pole) and azimuth psi, inset_m inward."""
    phi, psi = np.broadcast_arrays(np.asarray(phi, float), np.asarray(psi, float))
    base = np.stack([params.radius_m * np.sin(phi) * np.cos(psi),
                     params.radius_m * np.sin(phi) * np.sin(psi),
                     params.half_length_m * np.cos(phi)], axis=-1)                    # (..., 3)
    lower = phi > np.pi / 2
    psi_pattern = np.where(lower, psi - np.radians(params.offset_deg), psi)
    cos = np.cos(psi_pattern)
    pattern = params.bulge * (1 + cos) / 2 - params.dent * (1 - cos) / 2
    point = base * (1 + np.sin(2 * phi) ** 2 * pattern)[..., None]
    if inset_m:
        rho = np.linalg.norm(point, axis=-1, keepdims=True)
        point = point * (1 - inset_m / rho)
    return point


def ring_vertices(params, phis, inset_m=0.0):
    """Rings of vertices at the given polar angles (the first or last may be a pole, one vertex)."""
    psi = 2 * np.pi * np.arange(params.n_around) / params.n_around
    rings = []
    for phi in phis:
        if np.isclose(np.sin(phi), 0.0):
            rings.append(surface_point(params, phi, 0.0, inset_m)[None])
        else:
            rings.append(surface_point(params, np.full_like(psi, phi), psi, inset_m))
    return rings


def stitch_rings(rings, offsets, n):
    """Triangles between consecutive rings (a 1-vertex ring is a pole), outward from +z to -z."""
    faces = []
    for k in range(len(rings) - 1):
        a, b, j = offsets[k], offsets[k + 1], np.arange(n)
        jn = (j + 1) % n
        if len(rings[k]) == 1:
            faces.append(np.stack([np.full(n, a), b + j, b + jn], 1))
        elif len(rings[k + 1]) == 1:
            faces.append(np.stack([a + j, b + np.zeros(n, int), a + jn], 1))
        else:
            faces.append(np.stack([a + j, b + j, b + jn], 1))
            faces.append(np.stack([a + j, b + jn, a + jn], 1))
    return np.concatenate(faces)


def stack_rings(rings):
    """All rings' vertices in one array, and where each ring starts in it."""
    sizes = [len(r) for r in rings]
    offsets = np.concatenate([[0], np.cumsum(sizes)[:-1]])
    return np.concatenate(rings), offsets


def make_shell(params: ShellParams = ShellParams()) -> Mesh:
    """The closed outer surface: poles, n_rings bands per hemisphere, one shared seam ring."""
    validate(params)
    upper = np.pi / 2 * np.arange(params.n_rings + 1) / params.n_rings  # 0 .. pi/2 (seam included)
    phis = np.concatenate([upper, np.pi - upper[-2::-1]])  # mirror: the halves are identical
    rings = ring_vertices(params, phis)
    vertices, offsets = stack_rings(rings)
    return Mesh(vertices, stitch_rings(rings, offsets, params.n_around))


def edge_counts(mesh: Mesh) -> dict:
    """Faces per undirected edge, and whether each directed edge appears once (orientation)."""
    directed = np.concatenate([mesh.faces[:, [0, 1]], mesh.faces[:, [1, 2]], mesh.faces[:, [2, 0]]])
    undirected = np.sort(directed, axis=1)
    _, counts = np.unique(undirected, axis=0, return_counts=True)
    _, directed_counts = np.unique(directed, axis=0, return_counts=True)
    return {"per_edge": counts, "consistent": bool(directed_counts.max() == 1)}


def _solid_properties(mesh: Mesh):
    """Volume, first and second moments of the enclosed solid (unit density), exact."""
    a, b, c = (mesh.vertices[mesh.faces[:, k]] for k in range(3))                  # (M, 3) each
    det = np.einsum("ij,ij->i", a, np.cross(b, c))  # (M,) 6 x signed volume
    volume = det.sum() / 6  # divergence theorem: a signed tetrahedron of each face and the origin
    first = (det[:, None] * (a + b + c)).sum(0) / 24                              # integral of x dV
    s = a + b + c  # integral of x_i x_j over a tetrahedron at 0: det/120 (sum_k p_k p_k^T + s s^T)
    second = np.einsum("m,mi,mj->ij", det, a, a) + np.einsum("m,mi,mj->ij", det, b, b) \
        + np.einsum("m,mi,mj->ij", det, c, c) + np.einsum("m,mi,mj->ij", det, s, s)
    return volume, first, second / 120


def vertex_normals(mesh: Mesh) -> np.ndarray:
    """Area-weighted unit vertex normals (N, 3)."""
    a, b, c = (mesh.vertices[mesh.faces[:, k]] for k in range(3))
    face_normal = np.cross(b - a, c - a)  # (M, 3), 2 x area
    normals = np.zeros_like(mesh.vertices)
    for k in range(3):
        np.add.at(normals, mesh.faces[:, k], face_normal)
    return normals / np.linalg.norm(normals, axis=1, keepdims=True)


def mass_properties(mesh: Mesh, mass_kg: float, thickness_m: float | None = None) -> dict:
    """Volume (m^3), centroid (m), inertia about it (kg m^2) of a uniform solid of mass_kg."""
    if not (np.isfinite(mass_kg) and mass_kg > 0):
        raise ValueError(f"mass_kg={mass_kg!r} must be a positive number")
    volume, first, second = _solid_properties(mesh)
    if thickness_m is not None:     # a wall that thick inside the surface: outer solid minus inner
        if not (np.isfinite(thickness_m) and 0 < thickness_m < 0.5 * np.abs(mesh.vertices).max()):
            raise ValueError(f"thickness_m={thickness_m!r} must be in (0, half the shell's size)")
        inner = Mesh(mesh.vertices - thickness_m * vertex_normals(mesh), mesh.faces)
        v_in, f_in, s_in = _solid_properties(inner)
        volume, first, second = volume - v_in, first - f_in, second - s_in
    density, centroid = mass_kg / volume, first / volume
    second_c = density * second - mass_kg * np.outer(centroid, centroid)  # about the centroid
    inertia = np.trace(second_c) * np.eye(3) - second_c                            # I = tr(S) 1 - S
    return {"volume_m3": volume, "centroid_m": centroid, "inertia_kg_m2": inertia,
            "mass_kg": mass_kg}


def rotation(axis, angle):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k


def rolling_profile(mesh: Mesh, n: int = 180, step_deg: float = 0.05,
                    smooth_m: float | None = None) -> dict:
    """Quasi-static roll on flat ground, one turn about the motor axis, which starts horizontal
    along world y: at each roll angle alpha the shell tilts by beta about world x (the rolling
    direction) downhill from the last rest to the next local minimum of centroid height, as a slow
    roll does. The ground is a soft minimum of the vertex heights (width smooth_m, default 2.5 x the
    longest edge's sag edge^2 / 8 r), so facets make no rests of their own. tilt_deg: the motor axis
    above horizontal; contact_body_m (N, 3): the lowest vertex, body frame."""
    if not (isinstance(n, int) and n >= 8):
        raise ValueError(f"n={n!r} must be an integer >= 8")
    volume, first, _ = _solid_properties(mesh)
    points = mesh.vertices - first / volume  # about the centroid
    if smooth_m is None:
        edges = mesh.vertices[mesh.faces] - mesh.vertices[np.roll(mesh.faces, 1, axis=1)]  # (M,3,3)
        longest, radius = np.linalg.norm(edges, axis=2).max(), np.linalg.norm(points, axis=1).mean()
        smooth_m = 2.5 * longest ** 2 / (8 * radius)
    to_world = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])  # body z -> world y

    def heights(alpha, beta):
        return points @ (rotation([1, 0, 0], beta) @ to_world @ rotation([0, 0, 1], alpha))[2]
    def rest_height(alpha, beta):
        z = heights(alpha, beta)
        return -(z.min() - smooth_m * np.log(np.exp(-(z - z.min()) / smooth_m).sum()))

    step, beta = np.radians(step_deg), 0.0
    rolls, tilts, centroid_heights, contacts = np.radians(np.arange(n) * 360.0 / n), [], [], []
    for alpha in rolls:
        h = rest_height(alpha, beta)
        for direction in (1, -1):  # walk downhill, either way
            while beta < np.radians(80) and beta > -np.radians(80):
                h_next = rest_height(alpha, beta + direction * step)
                if h_next >= h:
                    break
                beta, h = beta + direction * step, h_next
        z = heights(alpha, beta)
        tilts.append(np.degrees(beta))
        centroid_heights.append(-z.min())
        contacts.append(mesh.vertices[int(z.argmin())])
    return {"roll_deg": np.degrees(rolls), "tilt_deg": np.array(tilts),
            "centroid_height_m": np.array(centroid_heights), "contact_body_m": np.array(contacts)}
