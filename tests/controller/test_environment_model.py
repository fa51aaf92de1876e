"""The environment model: insertion, planar patches, triangulation, PLY round trip."""

import numpy as np
import pytest
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import DiagramBuilder

from drake_skin.controller.autonomy.config import EnvironmentModelConfig
from drake_skin.controller.autonomy.environment_model import (
    EnvironmentModel,
    EnvironmentModelSystem,
    WorldContact,
    plane_basis,
    ply_string,
    read_ply,
    triangulate_plane,
)
from drake_skin.controller.stage import StageSystem

# A box [0.4, 0.6] x [-0.05, 0.05] x [0, 0.3]: points on its top and two side faces.
TOP = [(x, y, 0.3) for x in (0.42, 0.46, 0.50, 0.54) for y in (-0.03, 0.0, 0.03)]
LEFT = [(x, 0.05, z) for x in (0.42, 0.47, 0.52) for z in (0.20, 0.25)]
RIGHT = [(x, -0.05, z) for x in (0.45, 0.50, 0.55) for z in (0.10, 0.14)]
FACES = ((TOP, (0, 0, 1)), (LEFT, (0, 1, 0)), (RIGHT, (0, -1, 0)))


def box_model(config=None, noise=0.0, seed=1) -> EnvironmentModel:
    rng = np.random.default_rng(seed)
    model = EnvironmentModel(config)
    for points, normal in FACES:
        for p in points:
            n = np.asarray(normal, float) + noise * rng.standard_normal(3)
            model.insert(np.asarray(p) + 0.001 * noise * rng.standard_normal(3), n,
                         source="explore")
    return model


def test_plane_basis_is_right_handed_and_orthonormal():
    for n in ([0, 0, 1], [1, 0, 0], [0.3, -0.5, 0.8]):
        n = np.asarray(n, float) / np.linalg.norm(n)
        u, v = plane_basis(n)
        np.testing.assert_allclose(np.array([u, v, n]) @ np.array([u, v, n]).T, np.eye(3),
                                   atol=1e-12)
        np.testing.assert_allclose(np.cross(u, v), n, atol=1e-12)


def test_triangulate_plane_covers_a_grid_and_winds_along_the_normal():
    pts = np.array([(x, y, 0.0) for x in (0, 0.02, 0.04) for y in (0, 0.02)], float)
    for normal in ((0, 0, 1), (0, 0, -1)):
        faces = triangulate_plane(pts, np.asarray(normal, float), max_edge=0.05)
        assert len(faces) == 4  # a 3 x 2 grid: 2 cells, 2 triangles each
        a, b, c = (pts[faces[:, k]] for k in range(3))
        area = 0.5 * np.cross(b - a, c - a) @ np.asarray(normal, float)
        assert np.all(area > 0)
        np.testing.assert_allclose(area.sum(), 0.04 * 0.02)


def test_triangulate_plane_drops_long_edges_and_degenerate_input():
    pts = np.array([(0, 0, 0), (0.01, 0, 0), (0.0, 0.01, 0), (0.5, 0.5, 0)], float)
    faces = triangulate_plane(pts, np.array([0, 0, 1.0]), max_edge=0.05)
    assert len(faces) == 1 and set(faces[0]) == {0, 1, 2}
    line = np.array([(x, 0, 0) for x in (0, 0.01, 0.02, 0.03)], float)
    assert triangulate_plane(line, np.array([0, 0, 1.0]), 0.05).shape == (0, 3)
    assert triangulate_plane(pts[:2], np.array([0, 0, 1.0]), 0.05).shape == (0, 3)


def test_vertices_group_into_one_patch_per_face():
    model = box_model(noise=0.05)
    assert model.num_vertices == sum(len(points) for points, _ in FACES)
    assert len(model.patches) == 3
    for k, (points, normal) in enumerate(FACES):
        patch = model.patches[k]
        assert len(patch.members) == len(points)
        assert patch.normal @ np.asarray(normal, float) > 0.99


def test_close_points_are_merged_and_bad_ones_rejected():
    model = EnvironmentModel(EnvironmentModelConfig(min_spacing=0.004))
    assert model.insert((0, 0, 0), (0, 0, 1)) == 0
    assert model.insert((0.003, 0, 0), (0, 0, 1)) is None  # too close, same plane
    assert model.insert((0.003, 0, 0), (1, 0, 0)) == 1  # another plane: a new patch
    assert model.insert((np.nan, 0, 0), (0, 0, 1)) is None
    assert model.insert((0.1, 0, 0), (0, 0, 0)) is None
    assert model.num_vertices == 2 and len(model.patches) == 2


def test_to_triangles_gives_outward_faces_on_every_face():
    vertices, faces, normals = box_model().to_triangles()
    assert vertices.shape == normals.shape and faces.shape[1] == 3
    a, b, c = (vertices[faces[:, k]] for k in range(3))
    face_normals = np.cross(b - a, c - a)
    face_normals /= np.linalg.norm(face_normals, axis=1)[:, None]
    # Each triangle's normal agrees with its vertices' normals (outward).
    assert np.all(np.einsum("ij,ij->i", face_normals, normals[faces[:, 0]]) > 0.99)
    # Every face of the box has triangles.
    for _, normal in FACES:
        assert np.sum(face_normals @ np.asarray(normal, float) > 0.99) >= 2


def test_incremental_insertion_retriangulates_only_what_changed():
    model = box_model()
    _, faces_before, _ = model.to_triangles()
    model.insert((0.58, 0.03, 0.3), (0, 0, 1))
    _, faces_after, _ = model.to_triangles()
    assert len(faces_after) > len(faces_before)
    assert model.to_triangles()[1].tolist() == faces_after.tolist()  # stable when unchanged


def test_ply_round_trip(tmp_path):
    model = box_model()
    path = model.write_ply(tmp_path / "sub" / "env.ply")
    text = path.read_text()
    assert text.startswith("ply\nformat ascii 1.0\n")
    assert "element vertex 24" in text and "property list uchar int vertex_indices" in text
    vertices, normals, faces = read_ply(path)
    v0, f0, n0 = model.to_triangles()
    np.testing.assert_allclose(vertices, v0, atol=1e-6)
    np.testing.assert_allclose(normals, n0, atol=1e-6)
    assert faces.tolist() == f0.tolist()


def test_read_ply_fans_polygons_and_rejects_bad_files(tmp_path):
    quad = tmp_path / "quad.ply"
    quad.write_text("ply\nformat ascii 1.0\nelement vertex 4\nproperty float x\n"
                    "property float y\nproperty float z\nelement face 1\n"
                    "property list uchar int vertex_indices\nend_header\n"
                    "0 0 0\n1 0 0\n1 1 0\n0 1 0\n4 0 1 2 3\n")
    vertices, normals, faces = read_ply(quad)
    assert vertices.shape == (4, 3) and normals.shape == (0, 3)
    assert faces.tolist() == [[0, 1, 2], [0, 2, 3]]
    bad = tmp_path / "bad.ply"
    bad.write_text(quad.read_text().replace("4 0 1 2 3", "3 0 1 7"))
    with pytest.raises(ValueError, match="does not exist"):
        read_ply(bad)
    binary = tmp_path / "binary.ply"
    binary.write_text("ply\nformat binary_little_endian 1.0\nend_header\n")
    with pytest.raises(ValueError, match="ASCII"):
        read_ply(binary)
    with pytest.raises(ValueError, match="one normal per vertex"):
        ply_string(np.zeros((2, 3)), np.zeros((1, 3)), np.zeros((0, 3), int))


def test_system_takes_in_new_records_only():
    builder = DiagramBuilder()
    system = builder.AddSystem(StageSystem(EnvironmentModelSystem(EnvironmentModelConfig(
        update_period=0.01))))
    builder.ExportInput(system.GetInputPort("autonomy.recorded_contacts"), "records")
    builder.ExportOutput(system.GetOutputPort("environment.model"), "model")
    diagram = builder.Build()
    from pydrake.systems.analysis import Simulator

    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    records = tuple(WorldContact(0.0, 36, p, n, 1.0, "explore") for points, n in FACES
                    for p in points)
    port = diagram.get_input_port(0)
    port.FixValue(context, AbstractValue.Make(records[:10]))
    simulator.AdvanceTo(0.015)
    assert diagram.get_output_port(0).Eval(context).num_vertices == 10
    port.FixValue(context, AbstractValue.Make(records))
    simulator.AdvanceTo(0.035)
    model = system.state_of(context)["model"].model
    assert model.num_vertices == len(records)
    assert model.sources == ("explore",) * len(records)
    assert len(model.to_triangles()[1]) > 0


def test_slivers_along_a_traced_line_are_dropped():
    # Two traced legs (an L) with 0.1 mm of noise across the plane: the triangles
    # made of three points of one leg are slivers and must go.
    rng = np.random.default_rng(0)
    leg1 = [(x, 0.0, 0.0) for x in np.arange(0.0, 0.026, 0.005)]
    leg2 = [(0.025, y, 0.0) for y in np.arange(0.005, 0.021, 0.005)]
    pts = np.array(leg1 + leg2) + 1e-4 * rng.standard_normal((10, 3))
    unfiltered = triangulate_plane(pts, np.array([0, 0, 1.0]), max_edge=0.08, min_height=0.0,
                                   max_tilt_deg=90.0)
    faces = triangulate_plane(pts, np.array([0, 0, 1.0]), max_edge=0.08)
    assert 0 < len(faces) < len(unfiltered)
    assert len(faces) > 0
    a, b, c = (pts[faces[:, k]] for k in range(3))
    n = np.cross(b - a, c - a)
    n /= np.linalg.norm(n, axis=1)[:, None]
    assert n[:, 2].min() > 0.99
