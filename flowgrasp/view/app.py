"""The viewer: a viser server that draws snapshots and turns buttons into controller calls.

Controller calls run one at a time in the viewer's own worker thread, not in a browser's
callback, and every drawing call goes to the server's scene, which viser broadcasts to
all connected browsers. So any number of browsers can watch, and one that closes
mid-pick changes nothing for the run or the others.

A tracked sequence is tracked whole in the worker; then the frame slider (or the play
button, one frame every 1 / PLAY_FPS seconds) only chooses which of its frames is drawn.
"""

from __future__ import annotations

import logging
import os
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path

import numpy as np
import viser

from flowgrasp.options import check_host
from flowgrasp.view import stage
from flowgrasp.view.config import ViewConfig, free_port
from flowgrasp.view.controller import ViewController
from flowgrasp.view.gui import ANY_CATEGORY, NO_OBJECT, PAUSE, PLAY, Controls, build_controls
from flowgrasp.view.layers import SceneLayers
from flowgrasp.view.panel import render_panel
from flowgrasp.view.snapshot import Snapshot
from flowgrasp.view.tracked import TrackedFrame, TrackedSequence, track_lines

_log = logging.getLogger(__name__)

STREAM_HZ = 30.0
"""Most execution snapshots drawn per second; the pipeline may step faster."""
PLAY_FPS = 4.0
"""Frames of a tracked sequence the play button shows a second."""


class ViewerApp:
    """A viser server showing one pick, with buttons that drive a :class:`ViewController`.

    Args:
        controller: the pipeline behind the buttons; None shows what :meth:`show` is
            given, with the pipeline buttons disabled (a pick that streams into the view).
        cfg: host, port, the new-scene and candidate defaults, the export folder.
        camera_position_world: (3,) where browsers' cameras start; None aims at the
            first scene's objects.
        camera_look_at_world: (3,) the point they look at.
        camera_fov_deg: vertical field of view of the browsers' cameras.
        verbose: let viser print its own start-up lines.
    """

    def __init__(
        self,
        controller: ViewController | None = None,
        *,
        cfg: ViewConfig | None = None,
        camera_position_world: np.ndarray | None = None,
        camera_look_at_world: np.ndarray | None = None,
        camera_fov_deg: float = 50.0,
        verbose: bool = False,
    ) -> None:
        self._controller = controller
        self._cfg = cfg or ViewConfig()
        check_host(self._cfg.host)
        port = free_port(self._cfg.host, self._cfg.port)
        self.server = viser.ViserServer(host=self._cfg.host, port=port, verbose=verbose)
        stage.set_up(self.server, fov_deg=camera_fov_deg)
        self._camera_aimed = camera_position_world is not None
        if camera_position_world is not None:
            look_at = np.zeros(3) if camera_look_at_world is None else camera_look_at_world
            stage.aim_camera(
                self.server, position_world=camera_position_world, look_at_world=look_at
            )

        self._lock = threading.RLock()
        self._worker = ThreadPoolExecutor(max_workers=1, thread_name_prefix="flowgrasp-view")
        self._busy = False
        self._closed = False
        self._last_error: BaseException | None = None
        self._last_stream_draw = 0.0
        self._snapshot = Snapshot()
        self._sequence: TrackedSequence | None = None
        self._frame: TrackedFrame | None = None
        self._playing = threading.Event()
        self._player: threading.Thread | None = None
        self._play_round = 0
        self._selection_basis: tuple[tuple[str, ...], str | None] = ((), None)
        self._status = "idle"
        self._layers = SceneLayers(self.server)
        categories = () if controller is None else tuple(controller.categories)
        self.controls = build_controls(self.server.gui, cfg=self._cfg, categories=categories)
        self._wire(self.controls)
        self._sync_buttons()
        self._refresh_panel()

    @property
    def port(self) -> int:
        """The port actually served (viser moves on if the configured one is taken)."""
        return self.server.get_port()

    @property
    def url(self) -> str:
        return f"http://{self._cfg.host}:{self.port}"

    @property
    def snapshot(self) -> Snapshot:
        """The snapshot on screen (a tracked frame's scene, when one is shown)."""
        return self._snapshot

    @property
    def sequence(self) -> TrackedSequence | None:
        """The tracked sequence whose frames the slider shows, if any."""
        return self._sequence

    @property
    def frame(self) -> TrackedFrame | None:
        """The tracked frame on screen, if one is."""
        return self._frame

    def show(self, snapshot: Snapshot | TrackedFrame, *, status: str | None = None) -> None:
        """Draw ``snapshot`` for every browser (thread-safe). A plain snapshot (a new
        scene, estimate, plan or step) ends the sequence on screen; a tracked frame is one
        of it."""
        frame = snapshot if isinstance(snapshot, TrackedFrame) else None
        if frame is not None:
            snapshot = frame.snapshot
        if not isinstance(snapshot, Snapshot):
            raise TypeError(f"expected a Snapshot or a TrackedFrame, got {type(snapshot).__name__}")
        with self._lock:
            if frame is None and self._sequence is not None:
                self._end_sequence()
            self._snapshot, self._frame = snapshot, frame
            if status is not None:
                self._status = status
            if not self._camera_aimed and snapshot.objects:
                stage.aim_at_objects(self.server, snapshot)
                self._camera_aimed = True
            self._sync_selection(snapshot)
            self._layers.draw(
                snapshot,
                selected=self.controls.selected.value,
                tracks=() if frame is None else frame.tracks,
            )
            self._refresh_panel()

    def load_sequence(self, sequence: TrackedSequence) -> TrackedFrame:
        """Put ``sequence`` behind the frame slider and return its first frame (drawn by
        whoever shows it: the worker, for a submitted call)."""
        if not isinstance(sequence, TrackedSequence):
            raise TypeError(f"expected a TrackedSequence, got {type(sequence).__name__}")
        with self._lock:
            self._stop_playing()
            self._sequence = sequence
            slider, count = self.controls.frame, len(sequence.frames)
            slider.max = max(count - 1, 1)  # a slider needs a range: one frame still has 0-1
            slider.value = 0
            slider.disabled = False
            self.controls.play.disabled = count < 2
        return sequence.frames[0]

    def show_frame(self, index: int) -> None:
        """Draw frame ``index`` of the loaded sequence (clamped to its frames)."""
        with self._lock:
            if self._sequence is None:
                return
            frames = self._sequence.frames
            self.show(frames[min(max(int(index), 0), len(frames) - 1)])

    def play(self, playing: bool = True) -> None:
        """Start (or stop) stepping through the loaded sequence's frames, round and round."""
        with self._lock:
            if not playing or self._sequence is None or len(self._sequence.frames) < 2:
                self._stop_playing()
                return
            if self._playing.is_set():
                return
            self._playing.set()
            self._play_round += 1  # a player of an earlier round stops at its next frame
            self.controls.play.label, self.controls.play.icon = PAUSE, viser.Icon.PLAYER_PAUSE
            self._player = threading.Thread(
                target=self._play_loop,
                args=(self._play_round,),
                name="flowgrasp-view-play",
                daemon=True,
            )
            self._player.start()

    @property
    def playing(self) -> bool:
        return self._playing.is_set()

    def submit(self, label: str, call: Callable[[], Snapshot | TrackedFrame]) -> Future | None:
        """Run ``call`` in the worker and draw the snapshot it returns.

        Returns the call's future, or None (and tells the browsers) if another call runs.
        """
        with self._lock:
            if self._busy:
                self._notify("Busy", f"{label}: wait for '{self._status}' to finish")
                return None
            self._busy = True
            self._sync_buttons()
            self._status = f"{label}: running"
            self._refresh_panel()
        return self._worker.submit(self._run, label, call)

    def prepare(self) -> Future | None:
        """Build the configured scene, estimate its poses and plan: the ready scene."""
        if self._controller is None:
            raise RuntimeError("prepare() needs a controller")
        cfg = self._cfg

        def ready() -> Snapshot | TrackedFrame:
            self.show(self._new_scene(cfg.seed, cfg.category, cfg.objects, cfg.scene))
            self.show(self._controller.run_perception(num_candidates=cfg.num_candidates))
            planned = self._controller.plan()
            if cfg.sequence_kind is None:
                return planned
            self.show(planned)
            return self._track(cfg.sequence_kind, cfg.frames)

        return self.submit("ready scene", ready)

    @property
    def last_error(self) -> BaseException | None:
        """The exception of the latest controller call, or None if it succeeded."""
        return self._last_error

    def wait_idle(self, timeout: float | None = 60.0) -> None:
        """Block until the worker has finished every call submitted so far."""
        self._worker.submit(lambda: None).result(timeout=timeout)

    def export_html(self, path: Path | None = None) -> Path:
        """Write the current scene as a standalone HTML page (opens from file://)."""
        if path is None:
            stamp = time.strftime("%Y%m%d-%H%M%S")
            path = self._cfg.export_dir / f"flowgrasp-scene-{stamp}.html"
        path = Path(path)
        with self._lock:
            page = self.server.scene.as_html()
        path.parent.mkdir(parents=True, exist_ok=True)
        partial = path.with_name(path.name + ".partial")
        partial.write_text(page, encoding="utf-8")
        os.replace(partial, path)
        return path

    def serve_until_interrupted(self, message: str) -> None:
        """Print ``message`` and keep serving until Ctrl-C; then close."""
        print(message, flush=True)
        try:
            while True:
                time.sleep(1.0)
        except KeyboardInterrupt:
            pass
        finally:
            self.close()

    def close(self) -> None:
        """Let a running call finish, then stop the server."""
        with self._lock:
            self._stop_playing()
        if self._player is not None:
            self._player.join(timeout=5.0)
        self._worker.shutdown(wait=True)
        self._closed = True
        self.server.stop()

    def __enter__(self) -> ViewerApp:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    def _new_scene(
        self, seed: int, category: str | None, num_objects: int, kind: str | None = None
    ) -> Snapshot:
        return self._controller.new_scene(
            seed=int(seed), category=category, num_objects=int(num_objects), kind=kind
        )

    def _track(self, kind: str, frames: int) -> TrackedFrame:
        return self.load_sequence(self._controller.track_sequence(kind=kind, frames=int(frames)))

    def _end_sequence(self) -> None:
        self._stop_playing()
        self._sequence = None
        self.controls.frame.disabled = True
        self.controls.play.disabled = True

    def _stop_playing(self) -> None:
        if self._playing.is_set():
            self._playing.clear()
            self.controls.play.label, self.controls.play.icon = PLAY, viser.Icon.PLAYER_PLAY

    def _play_loop(self, round_: int) -> None:
        while True:
            time.sleep(1.0 / PLAY_FPS)
            with self._lock:
                if not self._playing.is_set() or self._play_round != round_ or self._closed:
                    return
                if self._sequence is None:
                    return
                slider = self.controls.frame
                # Its callback draws the frame, here as for a browser's move.
                slider.value = (int(slider.value) + 1) % len(self._sequence.frames)

    def _run(self, label: str, call: Callable[[], Snapshot | TrackedFrame]) -> None:
        start = time.perf_counter()
        self._last_error = None
        try:
            snapshot = call()
            self.show(snapshot, status=f"{label}: done in {time.perf_counter() - start:.1f} s")
        except Exception as exc:  # a failed call must not take the server down with it
            _log.exception("%s failed", label)
            self._last_error = exc
            with self._lock:
                self._status = f"{label}: failed ({type(exc).__name__}: {exc})"
                self._refresh_panel()
        finally:
            with self._lock:
                self._busy = False
                self._sync_buttons()

    def _on_step(self, snapshot: Snapshot) -> None:
        now = time.perf_counter()
        if now - self._last_stream_draw < 1.0 / STREAM_HZ:
            return
        self._last_stream_draw = now
        self.show(snapshot)

    def _sync_buttons(self) -> None:
        idle = self._controller is not None and not self._busy
        for button in self.controls.actions:
            button.disabled = not idle

    def _wire(self, controls: Controls) -> None:
        controller = self._controller
        if controller is None:
            self._wire_view(controls)
            return

        @controls.new_scene.on_click
        def _(_: viser.GuiEvent) -> None:
            category = controls.category.value
            self.submit(
                "new scene",
                lambda: self._new_scene(
                    controls.seed.value,
                    None if category == ANY_CATEGORY else category,
                    controls.num_objects.value,
                    controls.kind.value,
                ),
            )

        @controls.run_perception.on_click
        def _(_: viser.GuiEvent) -> None:
            num = int(controls.num_candidates.value)
            self.submit("perception", lambda: controller.run_perception(num_candidates=num))

        @controls.plan.on_click
        def _(_: viser.GuiEvent) -> None:
            self.submit("plan", controller.plan)

        @controls.execute.on_click
        def _(_: viser.GuiEvent) -> None:
            self.submit("execute", lambda: controller.execute(on_step=self._on_step))

        @controls.place.on_click
        def _(_: viser.GuiEvent) -> None:
            self.submit("place", lambda: controller.place(on_step=self._on_step))

        @controls.track_sequence.on_click
        def _(_: viser.GuiEvent) -> None:
            kind, frames = controls.sequence_kind.value, controls.frames.value
            self.submit("sequence", lambda: self._track(kind, frames))

        self._wire_view(controls)

    def _wire_view(self, controls: Controls) -> None:
        """Callbacks that only change what is shown: export, selection, layers, clients."""

        @controls.export.on_click
        def _(event: viser.GuiEvent) -> None:
            path = self.export_html()
            if event.client is not None:
                event.client.send_file_download(path.name, path.read_bytes())
                event.client.add_notification("Exported", f"saved {path}", auto_close_seconds=4.0)

        @controls.selected.on_update
        def _(_: viser.GuiEvent) -> None:
            with self._lock:
                tracks = () if self._frame is None else self._frame.tracks
                self._layers.draw(self._snapshot, selected=controls.selected.value, tracks=tracks)
                self._refresh_panel()

        @controls.frame.on_update
        def _(_: viser.GuiEvent) -> None:
            self.show_frame(controls.frame.value)

        @controls.play.on_click
        def _(_: viser.GuiEvent) -> None:
            self.play(not self._playing.is_set())

        for key, checkbox in controls.layers.items():
            checkbox.on_update(
                lambda event, key=key: self._layers.set_visible(key, event.target.value)
            )

        self.server.on_client_connect(lambda _: self._refresh_panel())
        self.server.on_client_disconnect(lambda _: self._refresh_panel())

    def _sync_selection(self, snapshot: Snapshot) -> None:
        # A user's choice of object holds until the objects with candidates or the target
        # change (a new scene, a new estimate); then the target is shown again.
        names = tuple(p.object_name for p in snapshot.poses) or (NO_OBJECT,)
        if (names, snapshot.target) == self._selection_basis:
            return
        self._selection_basis = (names, snapshot.target)
        selected = self.controls.selected
        if tuple(selected.options) != names:
            selected.options = names
        if snapshot.target in names:
            selected.value = snapshot.target

    def _refresh_panel(self) -> None:
        with self._lock:
            if self._closed:  # browsers disconnecting from a stopped server
                return
            content = render_panel(
                self._snapshot,
                selected=self.controls.selected.value,
                url=self.url,
                port=self.port,
                status=self._status,
                num_clients=len(self.server.get_clients()),
                sequence_lines=(
                    ()
                    if self._frame is None or self._sequence is None
                    else track_lines(self._frame, self._sequence)
                ),
            )
            # Streamed steps mostly leave the text as it was: send it only when it changes.
            if content != self.controls.panel.content:
                self.controls.panel.content = content

    def _notify(self, title: str, body: str) -> None:
        for client in self.server.get_clients().values():
            client.add_notification(title, body, auto_close_seconds=4.0)
