import os

import numpy as np
import pytest

import shell
from examples import print_shell, shell_gallery

SPHERE = shell.ShellParams(radius_m=0.07, half_length_m=0.07, bulge=0.0, dent=0.0)


@pytest.mark.parametrize(
    "params", [shell.ShellParams(), SPHERE, shell.ShellParams(bulge=0.3, dent=0.3)]
)
def test_mesh_is_watertight_and_outward(params):
    mesh = shell.make_shell(params)
    edges = shell.edge_counts(mesh)
    assert set(edges["per_edge"].tolist()) == {2}          # every edge shared by exactly two faces
    assert edges["consistent"]  # each directed edge once: one orientation
    # no duplicate seam vertices
    assert len(np.unique(mesh.vertices.round(12), axis=0)) == len(mesh.vertices)
    assert shell.mass_properties(mesh, 1.0)["volume_m3"] > 0                       # outward normals
    # Euler characteristic of a sphere: V - E + F = 2
    assert len(mesh.vertices) - len(edges["per_edge"]) + len(mesh.faces) == 2


def test_sphere_volume_and_inertia_within_one_percent():
    mesh = shell.make_shell(SPHERE)
    radius = 0.07
    assert np.allclose(mesh.vertices.__abs__().max(), radius)
    solid = shell.mass_properties(mesh, mass_kg=2.0)
    assert solid["volume_m3"] == pytest.approx(4 / 3 * np.pi * radius ** 3, rel=0.01)
    assert np.allclose(np.diag(solid["inertia_kg_m2"]), 0.4 * 2.0 * radius ** 2, rtol=0.01)
    assert np.abs(solid["inertia_kg_m2"] - np.diag(np.diag(solid["inertia_kg_m2"]))).max() < 1e-9
    assert np.abs(solid["centroid_m"]).max() < 1e-9
    wall = 0.003
    thin = shell.mass_properties(mesh, mass_kg=2.0, thickness_m=wall)
    inner = radius - wall
    # thick spherical shell
    exact = 0.4 * 2.0 * (radius ** 5 - inner ** 5) / (radius ** 3 - inner ** 3)
    assert np.allclose(np.diag(thin["inertia_kg_m2"]), exact, rtol=0.01)
    assert thin["volume_m3"] == pytest.approx(4 / 3 * np.pi * (radius ** 3 - inner ** 3), rel=0.01)


def test_default_size_like_the_robot():
    v = shell.make_shell(shell.ShellParams()).vertices
    across, along = np.ptp(v[:, 0]), np.ptp(v[:, 2])
    assert across == pytest.approx(0.135, abs=0.005) and along == pytest.approx(0.150, abs=0.002)


def test_hemispheres_identical_up_to_the_offset():
    params = shell.ShellParams()
    v = shell.make_shell(params).vertices
    upper, lower = v[v[:, 2] > 1e-12], v[v[:, 2] < -1e-12]
    # Turn the upper hemisphere 180 deg about x (it now faces down), then by the offset about z.
    turn_x = np.diag([1.0, -1.0, -1.0])
    c, s = np.cos(np.radians(params.offset_deg)), np.sin(np.radians(params.offset_deg))
    turn_z = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    moved = upper @ (turn_z @ turn_x).T
    distance = np.linalg.norm(moved[:, None] - lower[None], axis=2).min(1)
    assert distance.max() < 1e-12
    # and they are not mirror images of each other without the offset (the pattern really turns)
    plain = upper @ turn_x.T
    assert np.linalg.norm(plain[:, None] - lower[None], axis=2).min(1).max() > 1e-3


def test_tilt_changes_sign_within_a_turn_and_sphere_stays_level():
    profile = shell.rolling_profile(shell.make_shell(shell.ShellParams()), n=72)
    assert profile["tilt_deg"].max() > 10 and profile["tilt_deg"].min() < -10
    sphere = shell.rolling_profile(shell.make_shell(SPHERE), n=72)
    assert np.abs(sphere["tilt_deg"]).max() < 0.5
    assert np.ptp(sphere["centroid_height_m"]) < 2e-4          # faceting only
    # the contact point lies on the mesh, below the centroid of a level sphere
    assert np.allclose(np.linalg.norm(sphere["contact_body_m"], axis=1), 0.07)


def test_hull_departure_is_zero_for_a_sphere_and_grows_with_the_dent():
    assert shell_gallery.hull_departure(shell.make_shell(SPHERE)).max() < 1e-9
    default = shell_gallery.hull_departure(shell.make_shell(shell.ShellParams())).max()
    deep = shell_gallery.hull_departure(
        shell.make_shell(shell.ShellParams(bulge=0.3, dent=0.3))
    ).max()
    assert 1e-4 < default < deep


def test_stl_round_trip_and_obj(tmp_path):
    mesh = shell.make_shell(shell.ShellParams(n_around=16, n_rings=4))
    print_shell.write_stl(mesh, tmp_path / "s.stl")
    triangles = print_shell.read_stl(tmp_path / "s.stl")
    assert triangles.shape == (len(mesh.faces), 3, 3)
    (tmp_path / "short.stl").write_bytes(b"solid")
    with pytest.raises(ValueError, match="short.stl: 5 bytes is too short"):
        print_shell.read_stl(tmp_path / "short.stl")
    assert np.allclose(triangles / 1000, mesh.vertices[mesh.faces], atol=1e-7)
    print_shell.write_obj(mesh, tmp_path / "s.obj")
    lines = open(tmp_path / "s.obj").read().splitlines()
    assert sum(line.startswith("v ") for line in lines) == len(mesh.vertices)
    assert sum(line.startswith("f ") for line in lines) == len(mesh.faces)


def test_printable_halves_are_closed_walls():
    params = shell.ShellParams()
    halves = print_shell.printable_halves(params)
    outer = shell.make_shell(params)
    volumes = []
    for half in halves:
        edges = shell.edge_counts(half)
        assert set(edges["per_edge"].tolist()) == {2} and edges["consistent"]
        volumes.append(shell.mass_properties(half, 0.086)["volume_m3"])
    assert volumes[0] == pytest.approx(volumes[1], rel=1e-9)        # identical halves
    # the two walls together hold about area x thickness of material
    a, b, c = (outer.vertices[outer.faces[:, k]] for k in range(3))
    area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1).sum()
    assert sum(volumes) == pytest.approx(area * params.wall_m, rel=0.05)


@pytest.mark.parametrize(
    "field, value",
    [
        ("radius_m", -0.01),
        ("half_length_m", 0.0),
        ("dent", 0.95),
        ("bulge", -0.1),
        ("n_around", 7),
        ("n_around", 4),
        ("n_rings", 2),
        ("wall_m", 0.05),
        ("radius_m", float("nan")),
        ("radius_m", "0.06"),
        ("n_rings", True),
    ],
)
def test_bad_parameters_raise_with_name_value_and_range(field, value):
    with pytest.raises(ValueError) as error:
        shell.make_shell(shell.ShellParams(**{field: value}))
    assert field in str(error.value) and "[" in str(error.value)


def test_smoke_shell_gallery(tmp_path):
    results = shell_gallery.run(plot=True, out_dir=str(tmp_path), resolution=(32, 8))
    assert os.path.getsize(results["plot"]) > 10_000
    assert abs(results["sphere"]["tilt_max_deg"]) < 0.5 < results["default (ROCK)"]["tilt_max_deg"]
