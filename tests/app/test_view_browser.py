"""The web UI in a real headless Chromium: what it draws, what its buttons do, the export.

The viewer's camera is placed by the test, so every check knows where a thing projects on
screen and looks for its colour there: the target's orange point cloud, the chosen
grasp's magenta glyph, each instance's mask colour, each track's colour in a played
sequence. Screenshots land in ``test-artifacts/``.
"""

from __future__ import annotations

import shutil
import socket
import threading
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from test_view_synthetic import TARGET_POINTS_RGB, SyntheticController, ready_snapshot

from flowgrasp.view import ViewConfig
from flowgrasp.view.glyphs import (
    CHOSEN_GRASP_RGB,
    PLACE_TARGET_RGB,
    box_edges,
    gripper_edges,
    posed_segments,
)
from flowgrasp.view.panel import instance_label
from flowgrasp.view.snapshot import Snapshot

pytestmark = pytest.mark.browser

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
CHROMIUM_FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--enable-unsafe-swiftshader",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]
VIEWPORT = {"width": 1280, "height": 800}
ARTIFACTS = Path(__file__).resolve().parents[2] / "test-artifacts"

# The browsers' camera: from beyond the table, to the side of and above the two objects.
EYE_WORLD = np.array([1.2, -0.6, 0.65])
LOOK_AT_WORLD = np.array([0.5, 0.0, 0.12])
FOV_DEG = 50.0
EXECUTE_STEPS = 30
RENDER_TIMEOUT_S = 60.0
MASK_TOL = 30
GHOST_TOL = 80
"""The place target's lines render lit, well off their colour (yet far from the points')."""
"""Mask colours are drawn unlit: a pixel within this of one, per channel, is that mask's."""


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def _project(points_world: np.ndarray) -> np.ndarray:
    """(K, 3) world points -> (K, 2) pixels (x right, y down) of the browsers' camera."""
    forward = (LOOK_AT_WORLD - EYE_WORLD) / np.linalg.norm(LOOK_AT_WORLD - EYE_WORLD)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    d = np.asarray(points_world) - EYE_WORLD
    x, y, z = d @ right, d @ up, d @ forward
    w, h = VIEWPORT["width"], VIEWPORT["height"]
    tan = np.tan(np.deg2rad(FOV_DEG) / 2)
    return np.stack([w / 2 * (1 + x / z / (tan * w / h)), h / 2 * (1 - y / z / tan)], axis=1)


def _region(points_world: np.ndarray, pad: int = 20) -> tuple[slice, slice]:
    """Rows and columns of the screen box around the projection of ``points_world``."""
    px = _project(points_world.reshape(-1, 3))
    (x0, y0), (x1, y1) = px.min(0) - pad, px.max(0) + pad
    h, w = VIEWPORT["height"], VIEWPORT["width"]
    return slice(max(int(y0), 0), min(int(y1), h)), slice(max(int(x0), 0), min(int(x1), w))


def _near(image: np.ndarray, rgb: tuple[int, int, int], tol: int = 40) -> np.ndarray:
    """(H, W) mask of the pixels within ``tol`` of ``rgb`` in every channel."""
    return np.all(np.abs(image.astype(int) - np.array(rgb)) <= tol, axis=-1)


def _screenshot(page, name: str) -> np.ndarray:
    from io import BytesIO

    from PIL import Image

    ARTIFACTS.mkdir(exist_ok=True)
    png = page.screenshot(path=str(ARTIFACTS / name))
    return np.asarray(Image.open(BytesIO(png)).convert("RGB"))


def _wait_for(page, name: str, ok: Callable[[np.ndarray], bool]) -> np.ndarray:
    """Screenshots until ``ok`` holds (software WebGL loads meshes over seconds)."""
    deadline = time.monotonic() + RENDER_TIMEOUT_S
    image = _screenshot(page, name)
    while not ok(image) and time.monotonic() < deadline:
        time.sleep(0.5)
        image = _screenshot(page, name)
    return image


def _dismiss_software_rendering_notice(page) -> None:
    # The client warns about software WebGL; the notice would cover part of the scene.
    notice = page.locator("#webgl-software-rendering")
    try:
        notice.wait_for(timeout=5000)
    except Exception:  # no notice: hardware WebGL
        return
    notice.locator("button").click()
    notice.wait_for(state="detached", timeout=5000)


def _target_regions(snapshot: Snapshot) -> dict[str, tuple[slice, slice]]:
    grasps = snapshot.grasps
    c = grasps.chosen
    chosen = posed_segments(
        grasps.T_world_grasp[c : c + 1], gripper_edges(grasps.widths[c : c + 1])
    )
    target_points = snapshot.point_cloud.points_world[
        _near(snapshot.point_cloud.colors[None], TARGET_POINTS_RGB, tol=0)[0]
    ]
    return {"points": _region(target_points), "chosen": _region(chosen)}


def _assert_in_region(mask: np.ndarray, region: tuple[slice, slice], what: str) -> None:
    inside = int(mask[region].sum())
    assert inside >= 30, f"{what}: only {inside} pixels of its colour in its screen region"
    assert inside >= 0.9 * mask.sum(), f"{what}: its colour shows up outside its region"


def _assert_not_blank(image: np.ndarray) -> None:
    assert image.std() > 20, "screenshot is (nearly) one colour"
    assert len(np.unique(image.reshape(-1, 3), axis=0)) > 200, "screenshot has few colours"


def _scene_is_drawn(regions: dict[str, tuple[slice, slice]]) -> Callable[[np.ndarray], bool]:
    def ok(image: np.ndarray) -> bool:
        points = _near(image, TARGET_POINTS_RGB)[regions["points"]].sum()
        chosen = _near(image, CHOSEN_GRASP_RGB)[regions["chosen"]].sum()
        return points >= 30 and chosen >= 30

    return ok


def _masks_drawn(snapshot: Snapshot, least: int = 30) -> Callable[[np.ndarray], bool]:
    def ok(image: np.ndarray) -> bool:
        return all(_near(image, i.color, MASK_TOL).sum() >= least for i in snapshot.instances)

    return ok


def _toggle_layer(page, label: str) -> None:
    page.get_by_role("checkbox", name=label, exact=True).click()


@pytest.fixture(scope="module")
def browser(tmp_path_factory):
    if not Path(CHROMIUM).exists():
        # A failure, not a skip: a browser test that did not run must never read as a pass.
        pytest.fail(
            "Debian's chromium is not installed: `make browser-deps` installs it "
            "(apt-get install chromium), or deselect these tests with -m 'not browser'"
        )
    from playwright.sync_api import sync_playwright

    with sync_playwright() as playwright:
        context = playwright.chromium.launch_persistent_context(
            str(tmp_path_factory.mktemp("chromium-profile")),
            executable_path=CHROMIUM,
            args=CHROMIUM_FLAGS,
            headless=True,
            viewport=VIEWPORT,
        )
        yield context
        context.close()


def _viewer(controller: SyntheticController, snapshot: Snapshot):
    from flowgrasp.view.app import ViewerApp

    app = ViewerApp(
        controller,
        cfg=ViewConfig(port=_free_port(), num_candidates=40),
        camera_position_world=EYE_WORLD,
        camera_look_at_world=LOOK_AT_WORLD,
        camera_fov_deg=FOV_DEG,
    )
    app.show(snapshot, status="ready")
    return app


@pytest.fixture(scope="module")
def viewer():
    controller = SyntheticController(
        execute_steps=EXECUTE_STEPS, step_delay_s=0.02, hold_after_first_step=threading.Event()
    )
    app = _viewer(controller, ready_snapshot(controller, num_candidates=16))
    yield app
    controller.hold_after_first_step.set()  # never leave the worker waiting on a failed test
    app.close()


@pytest.fixture(scope="module")
def page(browser, viewer):
    page = browser.new_page()
    page.goto(viewer.url)
    page.wait_for_selector("canvas", timeout=30_000)
    page.get_by_text("Pose error").wait_for(timeout=30_000)
    _dismiss_software_rendering_notice(page)
    return page


def test_page_shows_the_point_cloud_and_the_chosen_grasp_where_they_project(page, viewer):
    assert f"(port {viewer.port})" in page.inner_text("body")
    regions = _target_regions(viewer.snapshot)
    image = _wait_for(page, "view_ready.png", _scene_is_drawn(regions))
    _assert_not_blank(image)
    _assert_in_region(_near(image, TARGET_POINTS_RGB), regions["points"], "point cloud")
    _assert_in_region(_near(image, CHOSEN_GRASP_RGB), regions["chosen"], "chosen grasp")


def test_run_perception_updates_the_panel_and_the_candidates(page, viewer):
    before_snapshot = viewer.snapshot
    pose = before_snapshot.pose_of(before_snapshot.target)
    corners = posed_segments(pose.samples_T_world_obj, box_edges(pose.size))
    region = _region(corners)
    before = _wait_for(
        page, "view_before_perception.png", _scene_is_drawn(_target_regions(before_snapshot))
    )

    page.get_by_role("button", name="Run perception").click()
    page.get_by_text(f"of {before_snapshot.target}: 40 candidates").wait_for(timeout=30_000)
    assert viewer.snapshot is not before_snapshot
    assert "Pose error:" in page.inner_text("body")

    def candidates_changed(image: np.ndarray) -> bool:
        diff = np.abs(image.astype(int) - before.astype(int)).sum(-1) > 60
        return diff[region].mean() > 0.03

    after = _wait_for(page, "view_after_perception.png", candidates_changed)
    assert candidates_changed(after), "the candidates on screen did not change"
    # The old plan is stale after a new estimate: its chosen grasp must be gone.
    assert _near(after, CHOSEN_GRASP_RGB).sum() < 10


def test_execution_survives_a_closing_browser_and_reaches_the_others(browser, page, viewer):
    controller = viewer._controller
    actor = browser.new_page()
    actor.goto(viewer.url)
    actor.get_by_role("button", name="Plan").click()
    page.get_by_text("chosen #").wait_for(timeout=30_000)

    actor.get_by_role("button", name="Execute").click()
    deadline = time.monotonic() + 30.0
    while controller.steps_done == 0 and time.monotonic() < deadline:
        time.sleep(0.05)
    assert controller.steps_done == 1, "the click did not start the execution"
    actor.close()  # mid-pick: the controller holds after its first step until told
    controller.hold_after_first_step.set()

    page.get_by_text("\u2714 success").first.wait_for(timeout=60_000)
    assert controller.steps_done == EXECUTE_STEPS
    assert viewer.last_error is None
    _screenshot(page, "view_executed.png")


def test_exported_page_renders_from_file_without_a_server(browser, tmp_path):
    controller = SyntheticController()
    snapshot = ready_snapshot(controller)
    app = _viewer(controller, snapshot)
    path = app.export_html(tmp_path / "scene.html")
    port = app.port
    app.close()
    with pytest.raises(OSError), socket.create_connection(("127.0.0.1", port), timeout=1):
        pass

    page = browser.new_page()
    page.goto(path.as_uri())
    page.wait_for_selector("canvas", timeout=30_000)
    _dismiss_software_rendering_notice(page)
    regions = _target_regions(snapshot)
    image = _wait_for(page, "view_export.png", _scene_is_drawn(regions))
    page.close()
    _assert_not_blank(image)
    _assert_in_region(_near(image, TARGET_POINTS_RGB), regions["points"], "point cloud")
    _assert_in_region(_near(image, CHOSEN_GRASP_RGB), regions["chosen"], "chosen grasp")


def test_predicted_instances_show_in_their_mask_colours_with_their_labels(browser):
    controller = SyntheticController(instances=True)
    snapshot = ready_snapshot(controller)
    right, wrong = snapshot.instances
    assert wrong.wrong and not right.wrong
    app = _viewer(controller, snapshot)
    try:
        page = browser.new_page()
        page.goto(app.url)
        page.wait_for_selector("canvas", timeout=30_000)
        page.get_by_text("predicted perception").wait_for(timeout=30_000)
        _dismiss_software_rendering_notice(page)
        image = _wait_for(page, "view_instances.png", _masks_drawn(snapshot))
        _assert_not_blank(image)
        panel = page.inner_text("body")
        for inst in snapshot.instances:
            mask = _near(image, inst.color, MASK_TOL)
            _assert_in_region(mask, _region(inst.points_world), f"instance {inst.id}")
            # Labels are drawn into the canvas: their text is checked on the server's node.
            label = app.server.scene.get_handle_by_name(f"/categories/{inst.id}/label")
            assert label.text == instance_label(inst)
            assert f"#{inst.id} {instance_label(inst)}" in panel
        assert "\u2717 (truly" in instance_label(wrong)
        # The masks cover the RGB points; the plain cloud is one checkbox away.
        assert _near(image, TARGET_POINTS_RGB)[_target_regions(snapshot)["points"]].sum() < 30
        _toggle_layer(page, "Instances")

        def rgb_back(im: np.ndarray) -> bool:
            masks = sum(_near(im, i.color, MASK_TOL).sum() for i in snapshot.instances)
            return masks < 10 and _scene_is_drawn(_target_regions(snapshot))(im)

        assert rgb_back(_wait_for(page, "view_instances_off.png", rgb_back))
        page.close()
    finally:
        app.close()


def test_real_pipeline_in_the_browser(browser):
    """The UI on the real pick pipeline (shipped model, PyBullet scene, planner): the
    ready scene shows the chosen grasp and the predicted instances in their mask colours,
    and "Run perception" re-estimates in the page."""
    from flowgrasp.pick_controller import make_controller
    from flowgrasp.view.app import ViewerApp

    cfg = ViewConfig(port=_free_port(), seed=4, category="mug", objects=2, num_candidates=30)
    controller = make_controller(cfg)
    app = ViewerApp(controller, cfg=cfg)
    try:
        app.prepare()
        app.wait_idle(timeout=300)
        assert app.last_error is None, app.last_error
        ready = app.snapshot
        assert ready.grasps is not None and ready.point_cloud is not None
        assert len(ready.poses) == 2
        page = browser.new_page()
        page.goto(app.url)
        page.wait_for_selector("canvas", timeout=30_000)
        page.get_by_text("Pose error").wait_for(timeout=30_000)
        _dismiss_software_rendering_notice(page)
        assert ready.instances and ready.panel.perception == "predicted"
        masks = _masks_drawn(ready)
        image = _wait_for(
            page,
            "view_pipeline.png",
            lambda im: _near(im, CHOSEN_GRASP_RGB).sum() > 30 and masks(im),
        )
        _assert_not_blank(image)
        assert _near(image, CHOSEN_GRASP_RGB).sum() > 30, "the chosen grasp is not on screen"
        shown = {i.id: int(_near(image, i.color, MASK_TOL).sum()) for i in ready.instances}
        assert masks(image), f"mask colour pixels per instance: {shown}"
        panel = page.inner_text("body")
        assert "predicted perception" in panel
        for inst in ready.instances:
            assert f"#{inst.id} {instance_label(inst)}" in panel
        # The colours are the masks' (not an object's that happens to look alike): they go
        # with the layer.
        _toggle_layer(page, "Instances")
        off = _wait_for(
            page,
            "view_pipeline_masks_off.png",
            lambda im: all(
                _near(im, i.color, MASK_TOL).sum() < shown[i.id] / 2 for i in ready.instances
            ),
        )
        for inst in ready.instances:
            assert _near(off, inst.color, MASK_TOL).sum() < shown[inst.id] / 2, inst
        _toggle_layer(page, "Instances")

        page.get_by_role("button", name="Run perception").click()
        deadline = time.monotonic() + 120
        while app.snapshot is ready and time.monotonic() < deadline:
            time.sleep(0.2)
        app.wait_idle(timeout=120)
        assert app.snapshot is not ready and app.last_error is None
        assert app.snapshot.grasps is None  # a new estimate makes the old plan stale
        page.get_by_text("stage: perception").wait_for(timeout=30_000)
        assert "Pose error" in page.inner_text("body")
        page.close()
    finally:
        app.close()


TRACK_LAYERS = ("Pose candidates", "Fused pose")
"""The layers of a track's coloured boxes (its label and truth are in others)."""


def _track_region(track) -> tuple[slice, slice]:
    poses = np.concatenate([track.samples_T_world_obj, track.T_world_fused[None]])
    return _region(posed_segments(poses, box_edges(track.size)))


def _tracks_drawn(frame) -> Callable[[np.ndarray], bool]:
    """Whether pixels near each track's colour (lines are drawn lit, a little off it) show
    where its boxes project."""

    def ok(image: np.ndarray) -> bool:
        return all(_near(image, t.color, 90)[_track_region(t)].sum() >= 30 for t in frame.tracks)

    return ok


def _assert_tracks_drawn(page, frame, name: str) -> None:
    """Each track's boxes are on screen where they project, in its own colour: the pixels
    that change when their layers are turned off lie in the tracks' regions, and those of
    each region are nearest its track's colour."""
    regions = {t.track_id: _track_region(t) for t in frame.tracks}
    for label in TRACK_LAYERS:  # the panel scrolls to a checkbox it clicks: before, not between
        page.get_by_role("checkbox", name=label, exact=True).scroll_into_view_if_needed()
    shown = _wait_for(page, f"{name}.png", _tracks_drawn(frame))
    for label in TRACK_LAYERS:
        _toggle_layer(page, label)

    def changed(image: np.ndarray) -> np.ndarray:
        return np.abs(image.astype(int) - shown.astype(int)).sum(-1) > 60

    def gone(image: np.ndarray) -> bool:
        return all(changed(image)[r].sum() >= 30 for r in regions.values())

    hidden = _wait_for(page, f"{name}_off.png", gone)
    clicked = [
        page.get_by_role("checkbox", name=label, exact=True).bounding_box()
        for label in TRACK_LAYERS
    ]
    for label in TRACK_LAYERS:
        _toggle_layer(page, label)
    mask = changed(hidden)
    for box in clicked:  # the clicked checkboxes change too (blue, like a track's colour)
        if box is not None:
            y0, x0 = max(int(box["y"]) - 4, 0), max(int(box["x"]) - 4, 0)
            mask[y0 : int(box["y"] + box["height"]) + 4, x0 : int(box["x"] + box["width"]) + 4] = 0
    union = np.zeros_like(mask)
    for r in regions.values():
        union[r] = True
    colors = np.array([t.color for t in frame.tracks], dtype=int)
    # Glyph pixels: changed, and near a track's colour where shown (the shadows, fitted to
    # what is drawn, also shift a little at the robot's and the table's edges).
    near = np.abs(shown.astype(int)[:, :, None, :] - colors[None, None]).sum(-1).min(-1) < 150
    glyph = mask & near
    assert (glyph & union).sum() >= 0.9 * glyph.sum(), "track glyphs drawn outside their regions"
    for k, track in enumerate(frame.tracks):
        pixels = shown[regions[track.track_id]][mask[regions[track.track_id]]].astype(int)
        # Each drawn pixel near a track colour counts for the nearest (the regions overlap,
        # and the fused pose's axes are red, green and blue).
        distance = np.abs(pixels[:, None, :] - colors[None]).sum(-1)
        votes = distance.argmin(1)[distance.min(1) < 150]
        own = int((votes == k).sum())
        assert own >= 30 and own > 0.5 * len(votes), f"{track.label}: {own} of {len(votes)}"


def test_a_tracked_sequence_plays_with_each_track_in_its_colour(page, viewer):
    frames = viewer.controls.frames.value
    page.get_by_role("button", name="Track sequence").click()
    page.get_by_text(f"1 of {frames} (turntable): 2 tracks").wait_for(timeout=30_000)
    assert viewer.last_error is None and viewer.frame is viewer.sequence.frames[0]
    _assert_tracks_drawn(page, viewer.frame, "view_sequence_first")
    assert "#0 can" in page.inner_text("body")

    page.get_by_role("button", name="Play").click()
    page.get_by_text(f"2 of {frames} (turntable)").wait_for(timeout=30_000)
    page.get_by_role("button", name="Pause").click()
    page.get_by_role("button", name="Play", exact=True).wait_for(timeout=10_000)
    assert not viewer.playing
    # Play goes round and round: whichever frame it stopped at is the one on the page.
    shown = viewer.frame
    page.get_by_text(f"{shown.index + 1} of {frames} (turntable)").wait_for(timeout=10_000)
    assert _tracks_drawn(shown)(_wait_for(page, "view_sequence_played.png", _tracks_drawn(shown)))


# Last in the file: the place moves the synthetic target, which the tests before rely on.
def test_the_place_target_shows_as_a_ghost_where_it_projects(page, viewer):
    page.get_by_role("button", name="Place").click()
    page.get_by_text("\u2714 placed").first.wait_for(timeout=60_000)
    assert viewer.last_error is None
    ghost = viewer.snapshot.place
    assert ghost is not None
    region = _region(posed_segments(ghost.T_world_target[None], box_edges(ghost.size)))
    checkbox = page.get_by_role("checkbox", name="Place target", exact=True)
    checkbox.scroll_into_view_if_needed()
    shown = _wait_for(
        page,
        "view_placed.png",
        lambda im: _near(im, PLACE_TARGET_RGB, GHOST_TOL)[region].sum() >= 30,
    )
    _toggle_layer(page, "Place target")

    def changed(image: np.ndarray) -> np.ndarray:
        return np.abs(image.astype(int) - shown.astype(int)).sum(-1) > 60

    hidden = _wait_for(page, "view_placed_off.png", lambda im: changed(im)[region].sum() >= 30)
    _toggle_layer(page, "Place target")
    # The ghost's pixels: those that go with its layer and are near its colour where shown
    # (not the clicked checkbox, nor the shadows' shift at the edges of what is drawn).
    ghost_pixels = changed(hidden) & _near(shown, PLACE_TARGET_RGB, GHOST_TOL)
    box = checkbox.bounding_box()
    if box is not None:
        y0, x0 = max(int(box["y"]) - 4, 0), max(int(box["x"]) - 4, 0)
        ghost_pixels[y0 : int(box["y"] + box["height"]) + 4, x0:] = False
    _assert_in_region(ghost_pixels, region, "place target")
