"""The skin layout: the bundled 45-segment file, the loader and its validation."""

import copy
import dataclasses
import functools
from pathlib import Path

import numpy as np
import pytest
from pydrake.common.yaml import yaml_dump, yaml_load_file
from pydrake.multibody.plant import AddMultibodyPlant, MultibodyPlantConfig
from pydrake.systems.framework import DiagramBuilder

from drake_skin.errors import CalibrationError, ConfigError
from drake_skin.model import robot_model
from drake_skin.signals import ROBOT_INSTANCE
from drake_skin.skin.layout import (
    SkinLayout,
    default_layout_path,
    load_skin_layout,
    save_skin_layout,
    segment_geometry_ids,
    skin_layout_from_config,
    skin_layout_to_config,
    validate_against_plant,
    validate_skin_layout,
)
from drake_skin.skin.segments import contact_points


@pytest.fixture(scope="module")
def layout() -> SkinLayout:
    return load_skin_layout()


@pytest.fixture(scope="module")
def station():
    """A finalized plant with the robot, its SceneGraph and a default context."""
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlant(
        MultibodyPlantConfig(time_step=1e-3, discrete_contact_approximation="lagged"), builder)
    robot_model.add_robot(plant)
    plant.Finalize()
    return plant, scene_graph, plant.CreateDefaultContext()


def test_bundled_layout_loads_with_45_segments(layout):
    assert default_layout_path() == robot_model.default_layout_path()
    assert Path(layout.source) == default_layout_path()
    assert layout.num_segments == 45
    np.testing.assert_array_equal(layout.ids, np.arange(1, 46))
    np.testing.assert_array_equal(layout.can_ids, 0x100 + layout.ids)
    assert len(set(layout.can_ids)) == 45 and layout.can_ids.max() <= 0x7FF
    assert layout.corners.shape == layout.normals.shape == (45, 4, 3)
    assert layout.voltages.shape == (45, 4, 2) and layout.bulge.shape == (45, 2)
    assert np.all(layout.k_press > 0) and np.all(layout.tare == 0)
    assert len(set(layout.geometry_names)) == 45
    links = list(layout.links)
    assert links.count("platform") == 10
    assert links.count("arm_link3") == links.count("arm_link5") == 8  # upper arm, forearm
    assert sum(link.startswith("arm_link") or link == "gripper_palm" for link in links) == 33
    assert layout.link_names[0] == "platform" and layout.index_of_id(44) == 43


def test_bundled_layout_matches_the_plant(layout, station):
    plant, scene_graph, _ = station
    validate_against_plant(layout, plant, scene_graph)
    validate_against_plant(layout, plant, scene_graph.model_inspector())
    gids = segment_geometry_ids(layout, plant, scene_graph)
    assert len(set(gids)) == 45
    inspector = scene_graph.model_inspector()
    robot = plant.GetModelInstanceByName(ROBOT_INSTANCE)
    for i, gid in enumerate(gids):
        frame = plant.GetBodyFrameIdOrThrow(plant.GetBodyByName(layout.links[i], robot).index())
        assert inspector.GetFrameId(gid) == frame
        assert inspector.GetName(gid) == f"robot::{layout.geometry_names[i]}"


def test_curved_patches_lie_on_their_cylinder(layout):
    """The bulge makes segments.contact_points trace the outer foam cylinder exactly."""
    curved = np.flatnonzero(layout.bulge[:, 0] > 0)
    assert len(curved) == 32 and np.all(layout.bulge[:, 1] == 0)
    grid = np.linspace(0.0, 1.0, 7)
    lam, alpha = (g.ravel() for g in np.meshgrid(grid, grid))
    for i in curved:
        R = np.linalg.norm(layout.corners[i, 0, :2])
        assert layout.bulge[i, 0] == pytest.approx(R * (1 - np.cos(np.pi / 4)), abs=1e-9)
        S, n = contact_points(layout.corners[i], layout.normals[i], lam, alpha, layout.bulge[i])
        np.testing.assert_allclose(np.linalg.norm(S[:, :2], axis=1), R, atol=1e-8)
        np.testing.assert_allclose(n[:, :2], S[:, :2] / R, atol=1e-8)  # radial
        # Orientation: dS/dlambda x dS/dalpha points outward.
        s = layout.corners[i]
        assert np.dot(np.cross(s[3] - s[0], s[1] - s[0]), layout.normals[i, 0]) > 0


def test_pads_face_each_other_on_the_finger_inner_faces(layout, station):
    plant, _, context = station
    robot = plant.GetModelInstanceByName(ROBOT_INSTANCE)
    pads = [layout.geometry_names.index(name) for name in robot_model.PAD_GEOMETRIES]
    assert [layout.links[i] for i in pads] == ["finger_left", "finger_right"]
    assert [int(layout.ids[i]) for i in pads] == [44, 45]
    centre, normal = [], []
    for i in pads:
        X_WB = plant.GetBodyByName(layout.links[i], robot).EvalPoseInWorld(context)
        centre.append(X_WB @ layout.corners[i].mean(axis=0))
        normal.append(X_WB.rotation() @ layout.normals[i, 0])
    assert np.dot(normal[0], normal[1]) == pytest.approx(-1.0)
    gap = centre[1] - centre[0]
    np.testing.assert_allclose(np.linalg.norm(gap), 0.06, atol=1e-9)  # default gap 6 cm
    assert np.dot(gap, normal[0]) == pytest.approx(0.06)  # left pad looks at the right one


def test_save_and_load_round_trip(layout, tmp_path):
    path = tmp_path / "calibrated.yaml"
    calibrated = dataclasses.replace(layout, voltages=layout.voltages * 0.9 + 0.1,
                                     tare=np.full(45, 0.05))
    save_skin_layout(calibrated, path, header="calibrated")
    again = load_skin_layout(path)
    assert again.source == str(path)
    for name in ("ids", "can_ids", "corners", "normals", "bulge", "voltages", "k_press", "tare"):
        np.testing.assert_allclose(getattr(again, name), getattr(calibrated, name), atol=1e-9)
    assert again.links == layout.links and again.geometry_names == layout.geometry_names
    assert path.read_text().startswith("# calibrated\nsegments:\n")
    cfg = skin_layout_to_config(layout)
    assert skin_layout_from_config(cfg, source="x").num_segments == 45
    with pytest.raises(CalibrationError, match="k_press"):
        save_skin_layout(dataclasses.replace(layout, k_press=-layout.k_press), path)


# --------------------------------------------------------------------------- bad files


def _segment(data: dict, segment_id: int) -> dict:
    return next(s for s in data["segments"] if s["id"] == segment_id)


def _set(segment_id: int, key: str, value):
    def edit(data):
        _segment(data, segment_id)[key] = value
    return edit


def _edit_array(segment_id: int, key: str, fn):
    def edit(data):
        seg = _segment(data, segment_id)
        seg[key] = np.asarray(fn(np.array(seg[key], dtype=float))).tolist()
    return edit


def _flip(a):
    return -a


def _scale_n2(a):
    a[1] *= 0.9
    return a


def _dart(v):
    v[2] = v[0] + 0.25 * (v[2] - v[0])  # v3 pulled inside: reflex corner
    return v


def _bow_tie(v):
    return v[[0, 1, 3, 2]]


# (case, edit, segment id named in the message, field named, error type)
FILE_CASES = [
    ("duplicate id", _set(7, "id", 3), 3, "id", ConfigError),
    ("duplicate can_id", _set(8, "can_id", 0x102), 8, "can_id", ConfigError),
    ("can_id not 11-bit", _set(9, "can_id", 0x800), 9, "can_id", ConfigError),
    ("nan corner", _edit_array(12, "corners", lambda a: np.where(a == a[0, 0], np.nan, a)),
     12, "corners", ConfigError),
    ("nan voltage", _edit_array(13, "voltages", lambda v: v * np.nan), 13, "voltages",
     CalibrationError),
    ("inward normals", _edit_array(14, "normals", _flip), 14, "normals", ConfigError),
    ("non-unit normal", _edit_array(15, "normals", _scale_n2), 15, "normals", ConfigError),
    ("non-convex quad", _edit_array(16, "voltages", _dart), 16, "voltages", CalibrationError),
    ("bow-tie quad", _edit_array(17, "voltages", _bow_tie), 17, "voltages", CalibrationError),
    ("k_press <= 0", _set(18, "k_press", 0.0), 18, "k_press", CalibrationError),
    ("unknown field", _set(19, "colour", "red"), 19, "colour", ConfigError),
    ("missing field", lambda d: _segment(d, 20).pop("normals"), 20, "normals", ConfigError),
    ("three corners", _edit_array(21, "corners", lambda a: a[:3]), 21, "corners", ConfigError),
    ("wrong type", _set(22, "k_press", "ten"), 22, "k_press", ConfigError),
    ("degenerate patch", _edit_array(23, "corners", lambda a: a[[0, 0, 0, 0]]), 23, "corners",
     ConfigError),
    ("geometry used twice", _set(2, "geometry", "skin_01"), 2, "geometry", ConfigError),
]


@functools.cache
def _bundled_data() -> dict:
    return yaml_load_file(str(default_layout_path()))


def _write(tmp_path: Path, edit) -> Path:
    data = copy.deepcopy(_bundled_data())
    edit(data)
    path = tmp_path / "layout.yaml"
    path.write_text(yaml_dump(data))
    return path


def _assert_names(error: ConfigError, path: Path, segment_id: int, field: str):
    message = str(error)
    assert message.startswith(f"{path}: segment {segment_id}: {field}: "), message
    assert error.where == str(path) and error.item == f"segment {segment_id}"
    assert error.field == field


@pytest.mark.parametrize("case, edit, segment_id, field, error", FILE_CASES,
                         ids=[c[0] for c in FILE_CASES])
def test_bad_file_is_rejected_naming_file_segment_and_field(tmp_path, case, edit, segment_id,
                                                            field, error):
    path = _write(tmp_path, edit)
    with pytest.raises(error) as info:
        load_skin_layout(path)
    _assert_names(info.value, path, segment_id, field)


def _shift_s1_along_normal(a):
    a[0] += 0.005 * np.array([1.0, 0.0, 0.0])  # segment 1 is on the platform front (+x)
    return a


def _transpose_patch(data, segment_id):
    """Swap lambda and alpha (corners s2 <-> s4): same surface, opposite orientation."""
    seg = _segment(data, segment_id)
    for key in ("corners", "normals", "voltages"):
        seg[key] = [seg[key][i] for i in (0, 3, 2, 1)]
    seg["bulge"] = seg["bulge"][::-1]


def _inward_but_consistent(data):
    # Flipped normals with the corner order flipped too pass the file checks; only
    # the geometry can tell that they point into the link.
    _transpose_patch(data, 30)
    seg = _segment(data, 30)
    seg["normals"] = (-np.array(seg["normals"])).tolist()


PLANT_CASES = [
    ("unknown link", _set(12, "link", "arm_link9"), 12, "link"),
    ("link of another body", _set(13, "link", "arm_link7"), 13, "geometry"),
    ("unknown geometry", _set(14, "geometry", "skin_99"), 14, "geometry"),
    ("corner 5 mm off", _edit_array(1, "corners", _shift_s1_along_normal), 1, "corners"),
    ("arm corner 5 mm off", _edit_array(25, "corners", lambda a: a * (1 + 0.005 / 0.063)), 25,
     "corners"),
    ("wrong bulge", _set(26, "bulge", [0.01, 0.0]), 26, "bulge"),
    ("inward normals", _inward_but_consistent, 30, "normals"),
]


@pytest.mark.parametrize("case, edit, segment_id, field", PLANT_CASES,
                         ids=[c[0] for c in PLANT_CASES])
def test_layout_not_matching_the_plant_is_rejected(tmp_path, station, case, edit, segment_id,
                                                   field):
    plant, scene_graph, _ = station
    path = _write(tmp_path, edit)
    layout = load_skin_layout(path)  # passes the file checks
    with pytest.raises(ConfigError) as info:
        validate_against_plant(layout, plant, scene_graph)
    _assert_names(info.value, path, segment_id, field)


def _rotate_patch(data, segment_id):
    """Start the corner map at s2: (lambda, alpha) -> (1 - alpha, lambda), same orientation."""
    seg = _segment(data, segment_id)
    for key in ("corners", "normals", "voltages"):
        seg[key] = [seg[key][i] for i in (1, 2, 3, 0)]
    seg["bulge"] = seg["bulge"][::-1]


def test_corner_order_must_keep_the_orientation(tmp_path, station):
    """Any corner order is fine as long as dS/dlambda x dS/dalpha stays outward."""
    plant, scene_graph, _ = station
    path = _write(tmp_path, lambda d: _transpose_patch(d, 30))
    with pytest.raises(ConfigError, match="segment 30: normals: n1 .* points inward"):
        load_skin_layout(path)  # outward normals, but the corners now run inward
    path = _write(tmp_path, lambda d: _rotate_patch(d, 30))
    rotated = load_skin_layout(path)
    validate_against_plant(rotated, plant, scene_graph)
    assert rotated.bulge[29].tolist() == [0.0, pytest.approx(0.016987807)]


def test_whole_file_errors(tmp_path):
    missing = tmp_path / "nope.yaml"
    with pytest.raises(ConfigError, match="no such file"):
        load_skin_layout(missing)
    path = tmp_path / "top.yaml"
    path.write_text("segments: []\n")
    with pytest.raises(ConfigError, match="segments: must be a non-empty list"):
        load_skin_layout(path)
    path.write_text("segment: []\n")
    with pytest.raises(ConfigError, match=r"top.yaml: segment: unknown field"):
        load_skin_layout(path)
    path.write_text("segments: [\n")
    with pytest.raises(ConfigError, match=r"top.yaml: YAML syntax: line 2, column 1: "):
        load_skin_layout(path)


def test_in_memory_layout_validation(layout):
    validate_skin_layout(layout)
    bad = dataclasses.replace(layout, ids=np.where(layout.ids == 5, 0, layout.ids))
    with pytest.raises(ConfigError, match="segment 0: id: must be a positive integer"):
        validate_skin_layout(bad)
    with pytest.raises(ConfigError, match="corners: expected shape"):
        validate_skin_layout(dataclasses.replace(layout, corners=layout.corners[:, :3]))
