"""The HTML recording opens in a real (headless) Chromium from disk and shows the robot.

A short ``push`` run (0.6 s: the hand touches segment 24 at about 0.5 s) is
recorded on a Meshcat on localhost, exported with ``record_html`` and
screenshotted by headless Chromium from a ``file://`` URL; so is an empty scene
with the same camera.  The robot's picture must differ from the empty one on
more than 1 % of the pixels, and the pressed segment's heat colour must show.
Chromium renders WebGL in software (SwiftShader) here: no GPU needed.
"""

from pathlib import Path

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from support.chromium import requires_chromium, screenshot_once

from drake_skin.controller.modes import EVENT_SYMBOL, ModeEvent
from drake_skin.run.builder import build_controller, make_controller_plant
from drake_skin.scenario import load_layout, load_scenario
from drake_skin.signals import (
    PORT_ARM_DESIRED_STATE,
    PORT_BASE_TWIST,
    PORT_GRIPPER_COMMAND,
    PORT_ROBOT_STATE,
    PORT_SKIN_FRAMES,
    Mode,
    SkinContacts,
)
from drake_skin.skin.segments import contact_points
from drake_skin.station.build import build_station, station_plant
from drake_skin.visualization.meshcat_server import record_html, start_meshcat, start_recording
from drake_skin.visualization.params import SkinVisualizerParams
from drake_skin.visualization.skin_visualizer import SkinVisualizer
from drake_skin.visualization.wiring import add_visualization

pytestmark = requires_chromium

#: The screenshot's size, CSS pixels at scale 1.
WIDTH, HEIGHT = 800, 600
#: Real time the page gets before the screenshot; then the recorded animation
#: (0.6 s) is paused on its last frame, whatever a loaded machine's frame rate.
SETTLE_MS = 2500
#: A camera on the side the hand comes from (position, target), world frame.
CAMERA = ((0.75, 1.2, 1.05), (0.1, 0.0, 0.6))

#: Resolves to true when a loaded Meshcat recording shows its final picture: every
#: texture in the scene has its image (a label's text arrives asynchronously) and
#: SETTLE_MS have passed; then the animation is paused on its last frame (seek
#: clamps to each clip, however far it got on a slow machine) and a resize, as a
#: user's window gives: Meshcat draws only when something changed, and a
#: texture's arrival is not such a change.  Two frames later the picture is final.
#: A page error shows up as an exception.
MESHCAT_SETTLED = f"""
    new Promise((done) => {{
      const start = performance.now();
      const texturesReady = () => {{
        let ready = true;
        viewer.scene.traverse((o) => {{
          for (const m of [].concat(o.material || []))
            if (m.map && !(m.map.image && m.map.image.width > 0)) ready = false;
        }});
        return ready;
      }};
      const frames = (n) => n ? requestAnimationFrame(() => frames(n - 1)) : done(true);
      const poll = () => {{
        if (typeof viewer !== "undefined" && texturesReady()
            && performance.now() - start > {SETTLE_MS}) {{
          viewer.animator.pause();
          viewer.animator.seek(Infinity);
          window.dispatchEvent(new Event("resize"));
          frames(2);
        }} else setTimeout(poll, 100);
      }};
      poll();
    }})"""


def screenshot(html: Path, png: Path, profile: Path) -> np.ndarray:
    """Chromium's screenshot of ``html`` (opened from disk) as an (H, W, 3) float array."""
    import matplotlib.image

    # Software WebGL on a loaded 2-core machine can stall a start-up: one more try,
    # with a fresh profile and more time, before the test fails.
    for attempt, timeout in enumerate((90, 240)):
        try:
            png.write_bytes(screenshot_once(html, Path(f"{profile}-{attempt}"), timeout,
                                            settle=MESHCAT_SETTLED, width=WIDTH, height=HEIGHT))
            break
        except (TimeoutError, RuntimeError):  # a step that never finished, or a crash
            if attempt:
                raise
    return matplotlib.image.imread(str(png))[..., :3]


def run_push(meshcat, seconds: float):
    scenario = load_scenario("push")
    layout = load_layout(scenario)
    builder = DiagramBuilder()
    station = builder.AddNamedSystem("station", build_station(scenario, meshcat=meshcat))
    controller = builder.AddNamedSystem("controller", build_controller(scenario, layout=layout))
    for port in (PORT_ARM_DESIRED_STATE, PORT_BASE_TWIST, PORT_GRIPPER_COMMAND):
        builder.Connect(controller.GetOutputPort(port), station.GetInputPort(port))
    for port in (PORT_SKIN_FRAMES, PORT_ROBOT_STATE):
        builder.Connect(station.GetOutputPort(port), controller.GetInputPort(port))
    # No legend: it has a red swatch, and the red count below is the pressed patch's.
    add_visualization(builder, station, controller, meshcat, layout, station_plant(station),
                      params=SkinVisualizerParams(legend=False), camera=CAMERA)
    simulator = Simulator(builder.Build())
    start_recording(meshcat)
    simulator.AdvanceTo(seconds)
    pressure = controller.GetOutputPort("skin.contacts").Eval(
        controller.GetMyContextFromRoot(simulator.get_context())).pressure
    return layout, pressure


def warm(image: np.ndarray) -> np.ndarray:
    """Pixels in the heat map's orange-red (the pressed patch, the force arrow)."""
    r, g, b = image[..., 0], image[..., 1], image[..., 2]
    return (r > 0.6) & (g < 0.5 * r) & (b < 0.3 * r)


def test_recording_opens_in_chromium_and_shows_the_robot(tmp_path):
    robot_meshcat = start_meshcat()
    layout, pressure = run_push(robot_meshcat, 0.6)
    assert pressure[layout.index_of_id(24)] > 10.0  # the hand presses segment 24
    robot_html = record_html(robot_meshcat, tmp_path / "push.html")

    empty_meshcat = start_meshcat()
    empty_meshcat.SetCameraPose(np.array(CAMERA[0]), np.array(CAMERA[1]))
    empty_html = record_html(empty_meshcat, tmp_path / "empty.html")

    robot = screenshot(robot_html, tmp_path / "push.png", tmp_path / "profile_robot")
    empty = screenshot(empty_html, tmp_path / "empty.png", tmp_path / "profile_empty")
    assert robot.shape == empty.shape == (600, 800, 3)
    # Not blank: a rendered scene, not one flat colour.
    assert robot.std() > 0.05 and empty.std() > 0.02
    assert len(np.unique((robot * 255).astype(np.uint8).reshape(-1, 3), axis=0)) > 500
    # The robot is there: a clear part of the picture differs from the empty scene.
    differs = np.abs(robot - empty).max(axis=2) > 0.1
    print(f"pixels differing from the empty scene: {differs.mean():.2%}; "
          f"heat-coloured: {warm(robot).sum()}")
    assert differs.mean() > 0.05, f"only {differs.mean():.2%} of the pixels differ"
    # Blue skin (the Push borders, the arm's skin) only in the robot's picture.
    blue = (robot[..., 2] > robot[..., 0] + 0.25)
    assert blue.mean() > 0.01 and (empty[..., 2] > empty[..., 0] + 0.25).mean() < 0.001
    # The pressed segment shows its heat colour (the axes' red x shows in both).
    assert warm(robot).sum() - warm(empty).sum() > 300


def test_symbol_label_text_renders(tmp_path):
    """A label is a textured in-memory OBJ: its text must reach the browser."""
    scenario = load_scenario(None)
    layout = load_layout(scenario)
    plant = make_controller_plant(scenario)
    meshcat = start_meshcat()
    builder = DiagramBuilder()
    vis = builder.AddSystem(SkinVisualizer(meshcat, layout, plant,
                                           SkinVisualizerParams(legend=False)))
    simulator = Simulator(builder.Build())
    ctx = vis.GetMyMutableContextFromRoot(simulator.get_mutable_context())
    vis.contacts_input.FixValue(ctx, SkinContacts.zeros(layout.num_segments))
    vis.modes_input.FixValue(ctx, np.full(layout.num_segments, float(Mode.PUSH)))
    vis.state_input.FixValue(ctx, np.zeros(26))  # the arm upright
    vis.events_input.FixValue(ctx, AbstractValue.Make(
        (ModeEvent(0.0, EVENT_SYMBOL, (24,), "double_tap"),)))
    simulator.AdvanceTo(0.1)
    # Look at segment 24 from outside, at the label.
    i = layout.index_of_id(24)
    c, n = contact_points(layout.corners[i], layout.normals[i], 0.5, 0.5, layout.bulge[i])
    X_WB = plant.EvalBodyPoseInWorld(plant.CreateDefaultContext(),
                                     plant.GetBodyByName(layout.links[i]))
    c, n = X_WB.multiply(c), X_WB.rotation().multiply(n)
    meshcat.SetCameraPose(c + 0.6 * n + [0, 0, 0.15], c + 0.06 * n + [0, 0, 0.04])
    shown = record_html(meshcat, tmp_path / "label.html")
    meshcat.SetProperty("/drake_skin/labels/double_tap", "visible", False)
    hidden = record_html(meshcat, tmp_path / "no_label.html")

    with_label = screenshot(shown, tmp_path / "label.png", tmp_path / "profile_label")
    without = screenshot(hidden, tmp_path / "no_label.png", tmp_path / "profile_no_label")
    changed = np.abs(with_label - without).max(axis=2) > 0.1
    paper = changed & (with_label.min(axis=2) > 0.8) & (np.ptp(with_label, axis=2) < 0.06)
    ink = changed & (with_label.max(axis=2) < 0.35)
    print(f"label: {changed.sum()} pixels changed, {paper.sum()} paper, {ink.sum()} ink")
    assert paper.sum() > 2000 and ink.sum() > 100
