"""Meshcat visualization: the skin drawing, the mode buttons, HTML recordings.

Everything runs against a real Meshcat server on localhost.  What the server
holds is read back with Meshcat's own test accessors (``_GetPackedTransform``,
``_GetPackedProperty``: the msgpack messages it would send a browser), and
button clicks arrive through ``_InjectWebsocketMessage``, the message a
browser sends.
"""

import base64
import re
import struct

import numpy as np
import pytest
from pydrake.common.value import AbstractValue
from pydrake.geometry import Box, ReadObjToTriangleSurfaceMesh
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from drake_skin.controller.modes import EVENT_SYMBOL, ModeEvent, ModeManager, SetMode
from drake_skin.controller.stage import StageSystem
from drake_skin.resources import MODELS_DIR
from drake_skin.run.builder import build_controller, make_controller_plant
from drake_skin.scenario import load_layout, load_scenario
from drake_skin.signals import (
    PORT_ARM_DESIRED_STATE,
    PORT_BASE_TWIST,
    PORT_GRIPPER_COMMAND,
    PORT_ROBOT_STATE,
    PORT_SKIN_FRAMES,
    ROBOT_INSTANCE,
    LinkWrenches,
    Mode,
    SkinContacts,
)
from drake_skin.skin.segments import contact_points
from drake_skin.station.build import build_station, station_plant
from drake_skin.visualization.colors import NEUTRAL_COLOR, heat_color, pressure_levels
from drake_skin.visualization.geometry import arrow_pose, patch_border, patch_surface
from drake_skin.visualization.meshcat_server import record_html, recording, start_meshcat
from drake_skin.visualization.mode_controls import MeshcatModeCommands, add_mode_controls
from drake_skin.visualization.params import SkinVisualizerParams
from drake_skin.visualization.skin_visualizer import SkinVisualizer
from drake_skin.visualization.wiring import add_robot_drawing, add_visualization

# --------------------------------------------------------------------------- msgpack


def _unpack(data: bytes, i: int = 0):
    """Decode the msgpack subset Meshcat's messages use; returns (value, next index)."""
    b = data[i]
    if b <= 0x7F:
        return b, i + 1
    if 0x80 <= b <= 0x8F or b in (0xDE,):
        n, i = (b & 0x0F, i + 1) if b != 0xDE else (struct.unpack(">H", data[i + 1:i + 3])[0],
                                                    i + 3)
        out = {}
        for _ in range(n):
            key, i = _unpack(data, i)
            out[key], i = _unpack(data, i)
        return out, i
    if 0x90 <= b <= 0x9F or b == 0xDC:
        n, i = (b & 0x0F, i + 1) if b != 0xDC else (struct.unpack(">H", data[i + 1:i + 3])[0],
                                                    i + 3)
        out = []
        for _ in range(n):
            value, i = _unpack(data, i)
            out.append(value)
        return out, i
    if 0xA0 <= b <= 0xBF:
        n = b & 0x1F
        return data[i + 1:i + 1 + n].decode(), i + 1 + n
    if b == 0xD9:
        n = data[i + 1]
        return data[i + 2:i + 2 + n].decode(), i + 2 + n
    if b == 0xCB:
        return struct.unpack(">d", data[i + 1:i + 9])[0], i + 9
    if b in (0xC2, 0xC3):
        return b == 0xC3, i + 1
    raise AssertionError(f"unexpected msgpack byte 0x{b:02x} at {i}")


def _pack_str(text: str) -> bytes:
    raw = text.encode()
    return (bytes([0xA0 | len(raw)]) if len(raw) < 32 else bytes([0xD9, len(raw)])) + raw


def _pack_event(**fields) -> bytes:
    """A msgpack map of str keys to str / float values (a browser's control event)."""
    out = bytes([0x80 | len(fields)])
    for key, value in fields.items():
        out += _pack_str(key)
        out += _pack_str(value) if isinstance(value, str) else b"\xcb" + struct.pack(">d", value)
    return out


def transform_of(meshcat, path) -> np.ndarray:
    """The 4×4 transform Meshcat holds for ``path``."""
    data = meshcat._GetPackedTransform(path)
    assert data, f"no transform at {path}"
    return np.array(_unpack(data)[0]["matrix"]).reshape(4, 4).T  # column-major


def property_of(meshcat, path, name):
    data = meshcat._GetPackedProperty(path, name)
    return _unpack(data)[0]["value"] if data else None


def html_messages(text: str) -> list[bytes]:
    """The msgpack messages a ``StaticHtml`` file replays (base64 data URIs)."""
    return [base64.b64decode(b) for b in
            re.findall(r"data:application/octet-binary;base64,([A-Za-z0-9+/=]+)", text)]


def message_type(message: bytes) -> str:
    """The ``type`` of a Meshcat message (its first field)."""
    key, i = _unpack(message, 1)
    assert key == "type"
    return _unpack(message, i)[0]


def click(meshcat, button: str) -> None:
    meshcat._InjectWebsocketMessage(_pack_event(type="button", name=button))


def slide(meshcat, slider: str, value: float) -> None:
    meshcat._InjectWebsocketMessage(_pack_event(type="slider", name=slider, value=float(value)))


# --------------------------------------------------------------------------- fixtures


@pytest.fixture(scope="module")
def meshcat():
    return start_meshcat()


@pytest.fixture(scope="module")
def scenario():
    return load_scenario(None)


@pytest.fixture(scope="module")
def layout(scenario):
    return load_layout(scenario)


@pytest.fixture(scope="module")
def plant(scenario):
    return make_controller_plant(scenario)


def pressed(layout, presses: dict[int, float], *, fault=()) -> SkinContacts:
    """Contacts with segment id -> pressure [N] pressed at the patch centre."""
    c = SkinContacts.zeros(layout.num_segments)
    c.stale[:] = False
    for segment_id, p in presses.items():
        i = layout.index_of_id(segment_id)
        point, normal = contact_points(layout.corners[i], layout.normals[i], 0.5, 0.5,
                                       layout.bulge[i])
        c.active[i] = True
        c.point[i], c.normal[i], c.pressure[i] = point, normal, p
        c.force[i] = -p * normal
        c.lam_alpha[i] = 0.5
    for segment_id in fault:
        c.fault[layout.index_of_id(segment_id)] = True
    return c


def rig(meshcat, layout, plant, params=None):
    """A diagram of one SkinVisualizer with its inputs fixed; returns (vis, simulator, ctx)."""
    builder = DiagramBuilder()
    vis = builder.AddSystem(SkinVisualizer(meshcat, layout, plant, params))
    diagram = builder.Build()
    simulator = Simulator(diagram)
    ctx = vis.GetMyMutableContextFromRoot(simulator.get_mutable_context())
    vis.contacts_input.FixValue(ctx, pressed(layout, {}))
    vis.modes_input.FixValue(ctx, np.full(layout.num_segments, float(Mode.PUSH)))
    q = np.zeros(26)
    vis.state_input.FixValue(ctx, q)
    return vis, simulator, ctx


# --------------------------------------------------------------------------- pure functions


def test_pressure_levels_and_heat_colours():
    levels = pressure_levels([0.0, -1.0, 1e-6, 2.5, 10.0, 19.9, 20.0, 80.0, np.nan], 20.0, 8)
    assert levels.tolist() == [0, 0, 1, 1, 4, 7, 7, 7, 0]
    assert heat_color(0, 8) == NEUTRAL_COLOR
    reds = [heat_color(k, 8) for k in range(1, 8)]
    greens = [g for _, g, _ in reds]
    assert np.all(np.diff(greens) < 0)  # yellow -> red: green falls monotonically
    assert reds[-1] == pytest.approx((0.85, 0.05, 0.05))
    with pytest.raises(ValueError, match="heat levels"):
        pressure_levels(1.0, 20.0, 1)
    with pytest.raises(ValueError, match="saturation"):
        pressure_levels(1.0, 0.0, 8)


def test_patch_mesh_lies_on_the_segment_surface(layout):
    i = layout.index_of_id(24)  # a curved patch on arm_link3
    assert np.any(layout.bulge[i] != 0)
    v, f = patch_surface(layout, i, resolution=5, lift=0.002)
    assert v.shape == (25, 3) and f.shape == (32, 3)
    assert f.min() == 0 and f.max() == 24
    t = np.linspace(0, 1, 5)
    lam, alpha = np.meshgrid(t, t, indexing="ij")
    c, n = contact_points(layout.corners[i], layout.normals[i], lam.ravel(), alpha.ravel(),
                          layout.bulge[i])
    np.testing.assert_allclose(v, c + 0.002 * n, atol=1e-12)
    np.testing.assert_allclose(v[[0, 4, 24, 20]], layout.corners[i] + 0.002 * layout.normals[i],
                               atol=1e-12)  # the grid's corners are s1, s2, s3, s4
    # The border ribbon: outer ring on the patch edge, inner ring inset, above the patch.
    vb, fb = patch_border(layout, i, resolution=5, width=0.2, lift=0.003)
    assert vb.shape == (32, 3) and fb.shape == (32, 3) and fb.max() == 31
    c0, n0 = contact_points(layout.corners[i], layout.normals[i], 0.0, 0.0, layout.bulge[i])
    np.testing.assert_allclose(vb[0], c0 + 0.003 * n0, atol=1e-12)
    ci, ni = contact_points(layout.corners[i], layout.normals[i], 0.2, 0.2, layout.bulge[i])
    np.testing.assert_allclose(vb[16], ci + 0.003 * ni, atol=1e-12)


def test_arrow_pose_points_z_along_the_vector():
    X = arrow_pose([1.0, 2.0, 3.0], [0.0, -2.0, 0.0])
    np.testing.assert_allclose(X.translation(), [1, 2, 3])
    np.testing.assert_allclose(X.rotation().matrix()[:, 2], [0, -1, 0], atol=1e-12)
    np.testing.assert_allclose(arrow_pose([0, 0, 0], [0, 0, 0]).rotation().matrix()[:, 2],
                               [0, 0, 1], atol=1e-12)  # a zero vector: +z


# --------------------------------------------------------------------------- SkinVisualizer


def test_links_posed_from_robot_state(meshcat, layout, plant):
    vis, simulator, ctx = rig(meshcat, layout, plant)
    q = np.zeros(26)
    q[0], q[2], q[4] = 1.25, 0.5, 0.7  # base x, base yaw, arm_joint2
    vis.state_input.FixValue(ctx, q)
    simulator.Initialize()
    pc = plant.CreateDefaultContext()
    plant.SetPositions(pc, plant.GetModelInstanceByName(ROBOT_INSTANCE), q[:13])
    for link in ("platform", "arm_link3", "finger_left"):
        X = plant.EvalBodyPoseInWorld(pc, plant.GetBodyByName(link)).GetAsMatrix4()
        np.testing.assert_allclose(transform_of(meshcat, vis.link_path(link)), X, atol=1e-12)
    np.testing.assert_allclose(transform_of(meshcat, vis.link_path("platform"))[:3, 3],
                               [1.25, 0.0, 0.0], atol=1e-12)
    # Every segment has its neutral patch and its mode border, and nothing else shows.
    assert len(vis.visible_paths()) == 2 * layout.num_segments
    assert meshcat.HasPath(vis.segment_path(24) + "/pressure_0")
    assert meshcat.HasPath(vis.segment_path(24) + "/mode_PUSH")
    assert meshcat.HasPath("/drake_skin/skin/platform/legend")


def test_pressure_mode_and_force_drawing(meshcat, layout, plant):
    vis, simulator, ctx = rig(meshcat, layout, plant)
    simulator.Initialize()
    seg = vis.segment_path(24)
    vis.contacts_input.FixValue(ctx, pressed(layout, {24: 30.0, 11: 10.0}, fault=(5,)))
    modes = np.full(layout.num_segments, float(Mode.PUSH))
    modes[layout.index_of_id(24)] = Mode.PULL
    vis.modes_input.FixValue(ctx, modes)
    simulator.AdvanceTo(0.1)
    visible = set(vis.visible_paths())
    assert {seg + "/pressure_7", seg + "/mode_PULL", seg + "/force",
            vis.segment_path(11) + "/pressure_4", vis.segment_path(5) + "/pressure_fault"
            } <= visible
    assert not {seg + "/pressure_0", seg + "/mode_PUSH"} & visible
    assert property_of(meshcat, seg + "/pressure_0", "visible") is False
    assert property_of(meshcat, seg + "/pressure_7", "visible") is True
    # The arrow's tip is the contact point, its length 30 N * 0.01 m/N (link frame).
    c = pressed(layout, {24: 30.0})
    i = layout.index_of_id(24)
    X = transform_of(meshcat, seg + "/force")
    np.testing.assert_allclose(X[:3, 2], c.force[i] / 30.0, atol=1e-12)
    np.testing.assert_allclose(X[:3, 3] + 0.3 * X[:3, 2], c.point[i], atol=1e-12)
    head = transform_of(meshcat, seg + "/force/head")
    assert head[2, 3] == pytest.approx(0.3)
    # The 30 mm head (6 shaft radii of 5 mm) ends at the tip; the shaft fills the rest.
    assert property_of(meshcat, seg + "/force/shaft", "scale")[2] == pytest.approx(0.3 - 0.03)
    # Release: back to neutral, the arrow hides.
    vis.contacts_input.FixValue(ctx, pressed(layout, {}))
    simulator.AdvanceTo(0.2)
    assert property_of(meshcat, seg + "/pressure_0", "visible") is True
    assert property_of(meshcat, seg + "/pressure_7", "visible") is False
    assert property_of(meshcat, seg + "/force", "visible") is False


def test_link_wrenches_drawn_at_their_control_points(meshcat, layout, plant):
    vis, simulator, ctx = rig(meshcat, layout, plant)
    wrench = np.zeros((2, 6))
    wrench[0] = [0.0, 0.0, 0.5, 8.0, 0.0, 0.0]  # [M; F] on arm_link3
    wrenches = LinkWrenches(("arm_link3", "arm_link5"), np.array([[0, 0, 0.1], [0, 0, 0]]),
                            wrench)
    vis.link_wrenches_input.FixValue(ctx, AbstractValue.Make(wrenches))
    simulator.Initialize()
    base = vis.link_path("arm_link3") + "/wrench"
    F = transform_of(meshcat, base + "/force")
    np.testing.assert_allclose(F[:3, 3], [0, 0, 0.1], atol=1e-12)
    np.testing.assert_allclose(F[:3, 2], [1, 0, 0], atol=1e-12)
    assert transform_of(meshcat, base + "/force/head")[2, 3] == pytest.approx(0.08)
    M = transform_of(meshcat, base + "/moment")
    np.testing.assert_allclose(M[:3, 2], [0, 0, 1], atol=1e-12)
    assert transform_of(meshcat, base + "/moment/head")[2, 3] == pytest.approx(0.1)
    assert not meshcat.HasPath(vis.link_path("arm_link5") + "/wrench/force")


def test_symbol_label_shows_then_hides(meshcat, layout, plant):
    params = SkinVisualizerParams(label_duration=0.5)
    vis, simulator, ctx = rig(meshcat, layout, plant, params)
    simulator.Initialize()
    events = (ModeEvent(0.1, "mode", (24,), "PUSH -> PULL (command)"),
              ModeEvent(0.1, EVENT_SYMBOL, (24, 25), "double_tap"))
    vis.events_input.FixValue(ctx, AbstractValue.Make(events))
    simulator.AdvanceTo(0.2)
    path = "/drake_skin/labels/double_tap"
    assert property_of(meshcat, path, "visible") is True
    assert meshcat.HasPath(path + "/text") and meshcat.HasPath(path + "/marker")
    assert not meshcat.HasPath("/drake_skin/labels/PUSH_-_PULL_command_")
    # Above the middle of the two segments' centres (robot at q = 0: link poses are fixed).
    pc = plant.CreateDefaultContext()
    pc_q = np.zeros(13)
    plant.SetPositions(pc, plant.GetModelInstanceByName(ROBOT_INSTANCE), pc_q)
    centres, normals = [], []
    for segment_id in (24, 25):
        i = layout.index_of_id(segment_id)
        c, n = contact_points(layout.corners[i], layout.normals[i], 0.5, 0.5, layout.bulge[i])
        X_WB = plant.EvalBodyPoseInWorld(pc, plant.GetBodyByName(layout.links[i]))
        centres.append(X_WB.multiply(c))
        normals.append(X_WB.rotation().multiply(n))
    out = np.mean(normals, axis=0)
    expected = (np.mean(centres, axis=0) + params.label_offset * out
                + [0, 0, params.label_height])
    X = transform_of(meshcat, path)
    np.testing.assert_allclose(X[:3, 3], expected, atol=1e-12)
    # Upright, its front (-y of the quad) facing out of the touched surface.
    np.testing.assert_allclose(X[:3, 2], [0, 0, 1], atol=1e-12)
    front = -X[:3, 1]
    np.testing.assert_allclose(front, [*out[:2], 0] / np.hypot(*out[:2]), atol=1e-12)
    simulator.AdvanceTo(0.7)
    assert property_of(meshcat, path, "visible") is False


def test_environment_mesh(meshcat, layout, plant):
    vis, simulator, ctx = rig(meshcat, layout, plant, SkinVisualizerParams(legend=False))
    vertices = np.array([[1.0, 0, 0], [1.0, 1, 0], [1.0, 0, 1]])
    vis.set_environment_mesh(vertices, [[0, 1, 2]])
    assert meshcat.HasPath("/drake_skin/environment")
    simulator.Initialize()  # re-created after the initialization's delete
    assert meshcat.HasPath("/drake_skin/environment")
    assert not meshcat.HasPath("/drake_skin/skin/platform/legend")
    with pytest.raises(ValueError, match="out of range"):
        vis.set_environment_mesh(vertices, [[0, 1, 3]])
    with pytest.raises(ValueError, match=r"\(V, 3\)"):
        vis.set_environment_mesh(vertices[:, :2], [[0, 1, 2]])
    vis.set_environment_mesh(None)
    assert not meshcat.HasPath("/drake_skin/environment")
    # A TriangleSurfaceMesh, directly.
    mesh = ReadObjToTriangleSurfaceMesh(str(MODELS_DIR / "sdf" / "meshes" / "skin_11.obj"))
    vis.set_environment_mesh(mesh)
    assert meshcat.HasPath("/drake_skin/environment")
    vis.set_environment_mesh(None)
    # (vertices, triangles) on the input port (an environment model's output).
    vis.environment_input.FixValue(ctx, AbstractValue.Make((vertices, np.array([[0, 1, 2]]))))
    simulator.AdvanceTo(0.05)
    assert meshcat.HasPath("/drake_skin/environment")

    class Model:  # the interface of controller.autonomy.environment_model.EnvironmentModel
        num_vertices = 4

        def to_triangles(self):
            v = np.array([[1.0, 0, 0], [1.0, 1, 0], [1.0, 0, 1], [1.0, 1, 1]])
            return v, np.array([[0, 1, 2], [1, 3, 2]]), np.tile([-1.0, 0, 0], (4, 1))

    class Empty(Model):
        num_vertices = 2

        def to_triangles(self):
            return np.zeros((2, 3)), np.zeros((0, 3), int), np.zeros((2, 3))

    vis.environment_input.FixValue(ctx, AbstractValue.Make(Empty()))
    simulator.AdvanceTo(0.6)  # redrawn at most every 0.5 s: the first publish after 0.53 s
    assert meshcat.HasPath("/drake_skin/environment/vertices")  # no triangles: dots only
    assert not meshcat.HasPath("/drake_skin/environment/mesh")
    vis.environment_input.FixValue(ctx, AbstractValue.Make(Model()))
    simulator.AdvanceTo(0.9)
    assert not meshcat.HasPath("/drake_skin/environment/mesh")
    simulator.AdvanceTo(1.1)
    assert meshcat.HasPath("/drake_skin/environment/mesh")


def test_needs_a_pose_source(meshcat, layout, plant):
    builder = DiagramBuilder()
    vis = builder.AddSystem(SkinVisualizer(meshcat, layout, plant))
    diagram = builder.Build()
    ctx = diagram.CreateDefaultContext()
    vctx = vis.GetMyMutableContextFromRoot(ctx)
    vis.contacts_input.FixValue(vctx, pressed(layout, {}))
    vis.modes_input.FixValue(vctx, np.zeros(layout.num_segments))
    with pytest.raises(RuntimeError, match="body_poses.*robot.state_measured"):
        diagram.ForcedPublish(ctx)


# --------------------------------------------------------------------------- wiring


def test_add_visualization_poses_from_sim_body_poses_and_records_html(tmp_path, scenario,
                                                                      layout):
    """Station + controller + add_visualization, as build_diagram wires them."""
    meshcat = start_meshcat()
    scenario = load_scenario("push")
    builder = DiagramBuilder()
    station = builder.AddNamedSystem("station", build_station(scenario))
    controller = builder.AddNamedSystem("controller", build_controller(scenario, layout=layout))
    for port in (PORT_ARM_DESIRED_STATE, PORT_BASE_TWIST, PORT_GRIPPER_COMMAND):
        builder.Connect(controller.GetOutputPort(port), station.GetInputPort(port))
    for port in (PORT_SKIN_FRAMES, PORT_ROBOT_STATE):
        builder.Connect(station.GetOutputPort(port), controller.GetInputPort(port))
    plant = station_plant(station)
    vis = add_visualization(builder, station, controller, meshcat, layout, plant)
    diagram = builder.Build()
    assert not vis.state_input.HasValue(vis.GetMyContextFromRoot(diagram.CreateDefaultContext()))
    simulator = Simulator(diagram)
    html = tmp_path / "run.html"
    with recording(meshcat, html):
        simulator.AdvanceTo(0.1)
    context = simulator.get_context()
    diagram.ForcedPublish(context)
    pc = plant.GetMyContextFromRoot(context)
    # The (forced) publish posed the links where the plant has them.
    X = plant.EvalBodyPoseInWorld(pc, plant.GetBodyByName("arm_link3")).GetAsMatrix4()
    np.testing.assert_allclose(transform_of(meshcat, vis.link_path("arm_link3")), X, atol=1e-9)
    text = html.read_text()
    assert text.startswith("<!DOCTYPE html>") and len(text) > 1_000_000
    messages = html_messages(text)
    kinds = [message_type(m) for m in messages]
    assert kinds.count("set_animation") == 1
    segment = vis.segment_path(24).encode()
    assert any(kind == "set_object" and segment + b"/pressure_0" in m
               for kind, m in zip(kinds, messages, strict=True))
    animation = messages[kinds.index("set_animation")]
    assert vis.link_path("arm_link3").encode() in animation  # the link's pose is animated


def test_robot_drawing_from_state_only(meshcat, scenario):
    """The hardware side: no plant in the diagram, the robot drawn from its state."""
    builder = DiagramBuilder()
    q = np.zeros(26)
    q[0] = 0.8
    source = builder.AddSystem(ConstantVectorSource(q))
    drawing = add_robot_drawing(builder, source.get_output_port(), meshcat, prefix="hw_robot")
    diagram = builder.Build()
    simulator = Simulator(diagram)
    simulator.Initialize()
    diagram.ForcedPublish(simulator.get_context())
    assert drawing.plant.num_positions() == 13
    # (A relative prefix lives under /drake, as the sim's "visualizer" does.)
    np.testing.assert_allclose(transform_of(meshcat, "hw_robot/robot/platform")[:3, 3],
                               [0.8, 0.0, 0.0], atol=1e-12)
    meshcat.Delete("hw_robot")


# --------------------------------------------------------------------------- mode buttons


def test_mode_buttons_issue_set_mode_commands(meshcat, layout):
    builder = DiagramBuilder()
    buttons = add_mode_controls(builder, meshcat, layout, period=0.05)
    modes = builder.AddSystem(StageSystem(ModeManager(layout)))
    builder.Connect(buttons.commands_output, modes.GetInputPort("modes.command"))
    diagram = builder.Build()
    simulator = Simulator(diagram)
    mctx = modes.GetMyMutableContextFromRoot(simulator.get_mutable_context())
    modes.GetInputPort("skin.contacts").FixValue(mctx, pressed(layout, {}))
    bctx = buttons.GetMyContextFromRoot(simulator.get_context())
    try:
        assert "Skin mode: PULL" in buttons.button_names
        assert "Skin: gripper_close" in buttons.button_names
        click(meshcat, "Skin mode: OFF")  # before the start: ignored
        simulator.AdvanceTo(0.06)
        assert buttons.commands_output.Eval(bctx) == ()
        # Segment 24 selected, "PULL" clicked: one command, for one poll period.
        slide(meshcat, buttons.slider_name, 24)
        click(meshcat, "Skin mode: PULL")
        simulator.AdvanceTo(0.11)
        assert buttons.commands_output.Eval(bctx) == (SetMode(Mode.PULL, segments=(24,)),)
        simulator.AdvanceTo(0.16)
        assert buttons.commands_output.Eval(bctx) == ()
        values = modes.GetOutputPort("skin.modes").Eval(
            modes.GetMyContextFromRoot(simulator.get_context()))
        assert values[layout.index_of_id(24)] == Mode.PULL
        assert np.sum(values == Mode.PULL) == 1
        # Slider at 0: all segments; a behaviour button in the same poll.
        slide(meshcat, buttons.slider_name, 0)
        click(meshcat, "Skin mode: OBSTACLE")
        click(meshcat, "Skin: gripper_close")
        simulator.AdvanceTo(0.21)
        assert buttons.commands_output.Eval(bctx) == (
            SetMode(Mode.OBSTACLE, segments="all"), "gripper_close")
        simulator.AdvanceTo(0.26)
        values = modes.GetOutputPort("skin.modes").Eval(
            modes.GetMyContextFromRoot(simulator.get_context()))
        assert np.all(values == Mode.OBSTACLE)
    finally:
        buttons.delete_controls()
    assert meshcat.GetButtonNames() == [] and meshcat.GetSliderNames() == []


def test_mode_buttons_snap_to_an_existing_segment(meshcat, layout):
    buttons = MeshcatModeCommands(meshcat, layout, modes=(Mode.PUSH,), behaviours=())
    try:
        slide(meshcat, buttons.slider_name, 45)
        assert buttons.selected_segments() == (45,)
        assert buttons.button_names == ("Skin mode: PUSH",)
    finally:
        buttons.delete_controls()


def test_record_html_without_a_recording(tmp_path):
    meshcat = start_meshcat()
    meshcat.SetObject("/box", Box(0.1, 0.1, 0.1))
    meshcat.SetTransform("/box", RigidTransform(RollPitchYaw(0, 0, 0.3), [0, 0, 0.5]))
    out = record_html(meshcat, tmp_path / "sub" / "box.html")
    assert out.exists() and out.stat().st_size > 1_000_000
