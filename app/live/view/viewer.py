"""The live app's Viser side: each browser tab gets its own session, 3-D scene and GUI.

    viewer = Viewer(manager, host="127.0.0.1", port=8080,
                    feedback_url="http://127.0.0.1:8000/feedback")
    viewer.start()      # serves http://127.0.0.1:8080
    viewer.stop()       # closes the tabs' sessions, then the server

A tab that connects gets a session from the `SessionManager` (or, at the cap, a "server full"
message and nothing else); when it disconnects, its session is closed. Everything a tab shows is
created through its own `client.scene` / `client.gui`. One view thread draws every tab at
VIEW_RATE_HZ from `Session.snapshot()`, each tab's frame batched in `client.atomic()`; the
sessions' 1 kHz loops never wait on it or on a browser. See docs/viewer.md.
"""

from __future__ import annotations

import html
import json
import logging
import math
import threading
import time
import warnings
from collections.abc import Callable
from typing import Any, TypeVar

import mujoco
import numpy as np
import viser

from app.live.protocol.registry import Study
from app.live.session_api import ServerFull, SessionHandle, Sessions
from app.live.snapshot import Snapshot
from app.live.view.experimenter import StudyPanel
from app.live.view.panel import CHART_EVERY, VIEW_RATE_HZ, Charts, FeedbackPanel, css
from app.live.view.scene import ARROWS, SessionScene
from app.loop.conditions import HANDS
from app.loop.shapes import SHAPES, shaped_path, spec_path
from controller import LawParams, ParameterError
from controller.params import MODES
from robot.look import Look, look
from robot.model import EE_SITE, HOME_Q, JOINT_NAMES

log = logging.getLogger(__name__)

# viser closes a tab's message buffer before it calls on_client_disconnect, so the view thread
# can draw one last frame into a buffer that is already closed, and viser warns that the frame
# will never be delivered. That is the outcome wanted: the disconnect callback stops the tab's
# drawing right after. (The warning is meant for handles written to long after, which the
# tabs never keep.)
warnings.filterwarnings(
    "ignore", message=r"Queued a \w+ on a closed connection", category=UserWarning
)

PARAM_SETTLE = 0.4
"""A typed parameter is applied once it has not changed for this long (s), so that the law is
not restarted at every keystroke."""
CAMERA_PRESETS = ("3-D", "Top-down")
HOW_TO = (
    "<b>How to</b> · Drag the red or green arrow at the gripper (the hand handle) around the "
    "<b>blue circle</b>, the way its arrowheads point, or the yellow dot on the "
    '<a href="{link}" target="_blank">feedback display</a> (the study\'s screen). '
    "<b>Mode</b>: <i>standalone</i> only complies, <i>shared</i> blends you and the robot (the "
    "paper's law), <i>impedance</i> pulls you to the circle."
)
"""What a first visit reads at the top of the GUI (HTML; `{link}`: the feedback page): what to
drag, where the feedback page is, what the modes are."""
Value = TypeVar("Value")


def _camera_pose(preset: str, center: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """(position m, look_at m, vertical fov rad) of a camera preset around the path's centre.
    3-D shows the whole arm and the task from the person's side (+x) and left (-y); top-down
    looks straight down from high above the hand, +x (away from the robot's base) up the
    screen, as the feedback panel."""
    if preset == "Top-down":
        return center + np.array([-1e-3, 0.0, 1.0]), center, math.radians(25.0)
    # From the person's left, 33 degrees above the circle's plane: the forearm, which lies
    # along y, is seen nearly end-on and hides little of the circle (~80 % of it is seen, the
    # rest behind the hand), which shows round enough to read its arrowheads.
    return (
        center + np.array([0.37, -0.85, 0.50]),
        center + np.array([-0.07, 0.0, -0.12]),
        math.radians(50.0),
    )


def _range_table() -> str:
    """Every law parameter's range and unit, as a markdown table shown under the inputs."""
    rows = [
        f"| {row['name']} | [{row['range'][0]:g}, {row['range'][1]:g}] | {row['unit']} |"
        for row in LawParams.table()
        if not isinstance(row["default"], bool)
    ]
    return "\n".join(["| parameter | range | unit |", "|---|---|---|", *rows])


def _param_step(default: float, low: float) -> float:
    """Arrow step of a parameter's number input: a tenth of the finest order of magnitude of
    its default and its lower bound, so that either can be typed exactly."""
    finest = min((abs(v) for v in (default, low) if v), default=1.0)
    return 10.0 ** (math.floor(math.log10(finest)) - 1)


def _set_value(handle: viser.GuiInputHandle[Value], value: Value) -> None:
    """Show `value` in a GUI input (viser sends it to the browser)."""
    # viser defines the setter of `value` apart from its getter (a method between them), which
    # mypy reads as a read-only property; the setter exists and is viser's way to update.
    handle.value = value  # type: ignore[misc]


class _Tab:
    """One browser tab: its session, its scene, its GUI, and the drag state of its handle."""

    def __init__(
        self,
        client: viser.ClientHandle,
        session: SessionHandle,
        model: mujoco.MjModel,
        feedback: str,
        study: Study | None = None,
    ) -> None:
        """`study`: the server's participants and protocols, for the tab's study panel."""
        self.client = client
        self.study = study
        self.session = session
        self._lock = threading.Lock()
        self._dragging = False
        self._pending: dict[str, tuple[float | bool, float]] = {}
        self._frame = 0
        self._shown: tuple[str, bool] | None = None
        """The (mode, autopilot) the GUI shows from the snapshots (`_update_gui`)."""
        self._draw = threading.Lock()
        """Held while a frame is drawn; `gone` is set under it, so no frame follows it."""
        self.gone = False
        """The browser has disconnected."""
        self.ended = False
        with client.atomic():
            self.scene = SessionScene(client.scene, model, session.path, self._on_drag)
            joiner = "&" if "?" in feedback else "?"  # the URL may carry ?token=
            self._build_gui(client.gui, f"{feedback}{joiner}session={session.id}")

    # Input from the browser ---------------------------------------------------------------

    def _on_drag(self, phase: str, position: np.ndarray) -> None:
        with self._lock:
            self._dragging = phase != "end"
            if not self._dragging:
                self.session.release_handle()
                return
        try:
            self.session.set_handle(position)
        except ValueError as e:
            self._notify("Handle", str(e))

    def _notify(self, title: str, message: str) -> None:
        self.client.add_notification(title, message, color="red", auto_close_seconds=6.0)

    def _command(self, title: str, action: Callable[[], object]) -> bool:
        """Run a session command for the GUI; a refusal is shown, never raised. Whether it
        was carried out."""
        try:
            action()
        except ValueError as e:
            self._notify(title, str(e))
            return False
        return True

    # GUI --------------------------------------------------------------------------------

    def _build_gui(self, gui: viser.GuiApi, feedback_link: str) -> None:
        session = self.session
        snap = session.snapshot()
        gui.add_markdown(f"**pbsc** · session `{session.id}`")
        gui.add_html(
            '<div style="padding: 0 0.75em; font-size: 0.875em; line-height: 1.45">'
            + HOW_TO.format(link=html.escape(feedback_link))
            + f'<br><a href="{html.escape(feedback_link)}" target="_blank">Open the feedback '
            "display</a></div>"
        )
        # The folders used most are open, the others closed and last but Live, so that every
        # folder's header fits in a 1400x900 window.
        with gui.add_folder("Control"):
            self.mode = gui.add_dropdown("Mode", MODES, initial_value=session.mode)
            self.autopilot = gui.add_checkbox(
                "Autopilot",
                snap.autopilot,
                hint="A simulated volunteer pushes the forearm instead of the mouse handle.",
            )
            self.safety = gui.add_markdown("")
            self.recover = gui.add_button("Recover", disabled=True, color="red", visible=False)
            camera = gui.add_button_group("Camera", CAMERA_PRESETS)
            show_arm = gui.add_checkbox(
                "Show arm", True, hint="Hide the arm to see the circle, the trail and the arrows."
            )
        with gui.add_folder("Trial"):
            self.volunteer = gui.add_text("Volunteer id", "V01")
            self.hand = gui.add_dropdown("Hand", HANDS, initial_value=HANDS[0])
            start = gui.add_button("Start trial", color="green")
            stop = gui.add_button("Stop trial")
            reset = gui.add_button("Reset", hint="Robot home, law at rest; stops a trial.")
            self.trial = gui.add_markdown("")
        self.study_panel = (
            None if self.study is None
            else StudyPanel(gui, self.client, self.study, session, self._notify)
        )  # fmt: skip
        with gui.add_folder("Path", expand_by_default=False):
            path_shape = gui.add_dropdown(
                "Path", SHAPES, initial_value=SHAPES[0], hint="The path traced (not during trials)."
            )
            path_file = gui.add_upload_button(
                "Path from file",
                hint='A JSON file {"points": [[x, y, z], ...], "three_d": false}, world m.',
            )
        with gui.add_folder("Feedback display", expand_by_default=False):
            self.panel = FeedbackPanel(session.path)
            self.panel_image = gui.add_image(
                self.panel.draw(snap.trail, snap.x, snap.x_d),
                format="jpeg",
                jpeg_quality=90,
            )
        with gui.add_folder("Law parameters", expand_by_default=False):
            gui.add_markdown(
                "Hover a name for its meaning; the ranges are listed below. A value out of "
                "range is refused with a message and the law keeps its last valid value."
            )
            self.param_error = gui.add_markdown("")
            self.params = {row["name"]: self._param_input(gui, row) for row in LawParams.table()}
            gui.add_markdown(_range_table())
        with gui.add_folder("Live"):
            self.readouts = gui.add_markdown("")
            self.charts = Charts(gui)

        # A refused choice is put back to the session's; a carried-out one is shown from then
        # on by the snapshots (`_update_gui`).
        @self.mode.on_update
        def _(event: viser.GuiEvent) -> None:
            if event.client is not None and not self._command(
                "Mode", lambda: session.set_mode(self.mode.value)
            ):
                _set_value(self.mode, session.mode)

        @self.autopilot.on_update
        def _(event: viser.GuiEvent) -> None:
            if event.client is not None and not self._command(
                "Autopilot", lambda: session.set_autopilot(self.autopilot.value)
            ):
                _set_value(self.autopilot, session.snapshot().autopilot)

        @self.recover.on_click
        def _(_: viser.GuiEvent) -> None:
            self._command("Recover", session.recover)

        @camera.on_click
        def _(_: viser.GuiEvent) -> None:
            # Top-down is the study's screen: the hand right above the EE would hide the circle.
            _set_value(show_arm, camera.value != "Top-down")
            self.set_camera(camera.value)

        @show_arm.on_update
        def _(_: viser.GuiEvent) -> None:
            self.scene.arm.visible = show_arm.value

        home = session.ee_home

        @path_shape.on_update
        def _(event: viser.GuiEvent) -> None:
            if event.client is not None:
                self._command("Path", lambda: session.set_path(shaped_path(path_shape.value, home)))

        @path_file.on_upload
        def _(_: viser.GuiEvent) -> None:
            def load() -> None:
                try:
                    spec = json.loads(path_file.value.content)
                except ValueError as error:
                    raise ParameterError(f"{path_file.value.name}: {error}") from None
                session.set_path(spec_path(spec, home))

            self._command("Path", load)

        @start.on_click
        def _(_: viser.GuiEvent) -> None:
            self._command(
                "Trial", lambda: session.start_trial(self.volunteer.value, self.hand.value)
            )

        @stop.on_click
        def _(_: viser.GuiEvent) -> None:
            self._command("Trial", session.stop_trial)

        @reset.on_click
        def _(_: viser.GuiEvent) -> None:
            self._command("Reset", session.reset)

    def set_camera(self, preset: str) -> None:
        """Move this tab's camera to a preset of CAMERA_PRESETS."""
        position, look_at, fov = _camera_pose(preset, self.session.center)
        camera = self.client.camera
        camera.up_direction = (0.0, 0.0, 1.0)
        camera.position = position
        camera.look_at = look_at
        camera.fov = fov

    def _param_input(self, gui: viser.GuiApi, row: dict[str, Any]) -> viser.GuiInputHandle[Any]:
        name, (low, high), unit = row["name"], row["range"], row["unit"]
        value = getattr(self.session.params, name)
        hint = f"{row['doc']}. Range [{low:g}, {high:g}]{' ' + unit if unit else ''}."
        label = f"{name} ({unit})" if unit else name
        handle: viser.GuiInputHandle[Any]
        if isinstance(row["default"], bool):
            handle = gui.add_checkbox(label, value, hint=hint)
        else:
            handle = gui.add_number(label, value, step=_param_step(row["default"], low), hint=hint)

        @handle.on_update
        def _(event: viser.GuiEvent) -> None:
            if event.client is not None:
                with self._lock:
                    self._pending[name] = (handle.value, time.monotonic())

        return handle

    # Drawing (view thread) ----------------------------------------------------------------

    def refresh(self) -> None:
        """Draw the session's latest snapshot into this tab (one atomic batch)."""
        with self._draw:
            if self.gone:
                return
            self._apply_settled_params()
            snap = self.session.snapshot()
            with self.client.atomic():
                if snap.closed:
                    self._end()
                    return
                if self.session.path is not self.scene.path:  # chosen between trials
                    self.scene.draw_path(self.session.path)
                    self.panel = FeedbackPanel(self.session.path)
                with self._lock:
                    self.scene.update(snap, not self._dragging)
                self._update_gui(snap)
            self._frame += 1

    def disconnect(self) -> None:
        """The browser is gone: draw no more, close the session."""
        with self._draw:
            self.gone = True
        self.session.close()

    def _apply_settled_params(self) -> None:
        now = time.monotonic()
        with self._lock:
            settled = {k: v for k, (v, t) in self._pending.items() if now - t >= PARAM_SETTLE}
            for name in settled:
                del self._pending[name]
        if not settled:
            return
        try:
            self.session.set_params(**settled)
        except (ParameterError, ValueError) as e:
            self.param_error.content = f"**Refused:** {e}"
        else:
            self.param_error.content = ""

    def _update_gui(self, snap: Snapshot) -> None:
        # The mode and the autopilot are shown when the session's change, not at every frame:
        # a frame written between a choice in the browser and its callback would turn the
        # choice back before the callback reads it (a mode switch lost under load).
        if (snap.mode, snap.autopilot) != self._shown:
            self._shown = (snap.mode, snap.autopilot)
            _set_value(self.mode, snap.mode)
            _set_value(self.autopilot, snap.autopilot)
        with self._lock:
            pending = set(self._pending)
        if not self.param_error.content:
            for name, handle in self.params.items():
                if name not in pending:
                    _set_value(handle, snap.params[name])
        ok = snap.safety_ok
        self.safety.content = (
            "Safety: **ok**" if ok else f"Safety: **stopped** — {snap.safety_message}"
        )
        self.recover.disabled = ok
        self.recover.visible = not ok
        self.trial.content = trial_line(snap)
        self.readouts.content = _readouts(snap)
        self.charts.add(snap)
        if self._frame % CHART_EVERY == 0:
            self.charts.send()
            self.panel_image.image = self.panel.draw(snap.trail, snap.x, snap.x_d)
            if self.study_panel is not None:
                self.study_panel.update()

    def _end(self) -> None:
        if not self.ended:
            self.ended = True
            self.client.gui.reset()
            self.client.scene.reset()
            self.client.gui.add_markdown("## Session ended\nReload the page for a new session.")


def _ee_home(model: mujoco.MjModel) -> np.ndarray:
    """The `ee` site's position at HOME_Q (m), where the study's circle starts."""
    data = mujoco.MjData(model)
    for name, q in zip(JOINT_NAMES, HOME_Q, strict=True):
        data.qpos[model.joint(name).qposadr[0]] = q
    mujoco.mj_kinematics(model, data)
    return data.site(EE_SITE).xpos.copy()


def trial_line(snap: Snapshot) -> str:
    """The Trial folder's status: the trial, its loops and time, and why nothing is recorded
    when recording fails (a full disk: docs/recording.md)."""
    return (
        f"Trial: **{snap.trial_status}**"
        + (f" (#{snap.trial_id})" if snap.trial_id is not None else "")
        + f" · loop {snap.loop_count} of {snap.trial_loops} · {snap.trial_time:.1f} s"
        + ("" if snap.recording else f"\n\n**Not recording** — {snap.recording_message}")
    )


def _readouts(snap: Snapshot) -> str:
    """The live numbers as a markdown table."""
    f, v_s = np.linalg.norm(snap.f), np.linalg.norm(snap.v_s)
    disagreement = snap.disagreement
    rows = (
        (
            "eta_h / eta_r / eta_s",
            f"{snap.eta_h:.2f} / {snap.eta_r:.2f} / {snap.eta_s:.2f}",
        ),
        ("eta_exec", f"{snap.eta_exec:.2f}"),
        ("\\|f\\|", f"{f:.2f} N"),
        ("\\|v_s\\|", f"{100 * v_s:.1f} cm/s"),
        ("disagreement", "–" if disagreement is None else f"{disagreement:.0f} %"),
        ("rho", f"{1000 * snap.rho:.1f} mm"),
        ("real-time factor", f"{snap.rtf:.2f} ({snap.overruns} late steps)"),
    )
    legend = " · ".join(
        f'<span style="color:{css(s.color)}">■</span> {n}' for n, s in ARROWS.items()
    )
    return "| | |\n|---|---|\n" + "\n".join(f"| {k} | {v} |" for k, v in rows) + f"\n\n{legend}"


class Viewer:
    """The Viser server of the live app: one session per tab, drawn by one view thread."""

    def __init__(
        self,
        manager: Sessions,
        host: str = "127.0.0.1",
        port: int = 8080,
        feedback_url: str = "http://127.0.0.1:8000/feedback",
        study: Study | None = None,
        drawn: Look | None = None,
    ) -> None:
        """`feedback_url`: the feedback page (possibly with `?token=`); each tab links to it
        with its `session={id}` added. `study`: the participants and protocols the tabs'
        study panels drive (None: no study panel). `drawn`: the arm drawn (None: robot.look's
        choice for the manager's model, menagerie's meshes when franky-sim is installed)."""
        self.manager = manager
        self.study = study
        self.host = host
        self.requested_port = port
        self.feedback_url = feedback_url
        self.look = drawn or look(manager.model)
        self.model = self.look.model
        """The drawn arm's MJCF, only read (for its geoms and forward kinematics)."""
        self.server: viser.ViserServer | None = None
        self._tabs: dict[int, _Tab | None] = {}
        """Client id -> its tab; None while the tab is being built."""
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    @property
    def port(self) -> int:
        """The port served (Viser takes the next free one if the requested port is taken)."""
        return self.server.get_port() if self.server else self.requested_port

    @property
    def url(self) -> str:
        return f"http://{self.host}:{self.port}"

    def sessions(self) -> dict[int, SessionHandle]:
        """Client id -> session of every tab that has one."""
        with self._lock:
            return {cid: tab.session for cid, tab in self._tabs.items() if tab is not None}

    def tab_scene(self, client_id: int) -> SessionScene | None:
        """The scene of a connected tab (for tests and tools), None if it has none."""
        with self._lock:
            tab = self._tabs.get(client_id)
        return tab.scene if tab else None

    def start(self) -> None:
        """Serve on host:port and start the view thread."""
        server = viser.ViserServer(
            host=self.host, port=self.requested_port, label="pbsc", verbose=False
        )
        position, look_at, fov = _camera_pose(CAMERA_PRESETS[0], _ee_home(self.model))
        server.initial_camera.position = position
        server.initial_camera.look_at = look_at
        server.initial_camera.fov = fov
        server.initial_camera.up = (0.0, 0.0, 1.0)
        server.on_client_connect(self._connect)
        server.on_client_disconnect(self._disconnect)
        self.server = server
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="viewer", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        """Stop drawing, close every tab's session, stop the server."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        with self._lock:
            tabs = [tab for tab in self._tabs.values() if tab is not None]
            self._tabs.clear()
        for tab in tabs:
            tab.disconnect()
        if self.server is not None:
            self.server.stop()
            self.server = None

    # Tabs ---------------------------------------------------------------------------------

    def _connect(self, client: viser.ClientHandle) -> None:
        try:
            session = self.manager.create("viewer")
        except ServerFull as e:
            client.gui.add_markdown(f"## Server full\n{e}")
            client.add_notification("Server full", str(e), color="red", with_close_button=False)
            return
        with self._lock:
            self._tabs[client.client_id] = None
        try:
            tab = _Tab(client, session, self.model, self.feedback_url, self.study)
        except Exception:
            log.exception("building the tab of client %d failed", client.client_id)
            with self._lock:
                self._tabs.pop(client.client_id, None)
            session.close()
            return
        with self._lock:
            if client.client_id in self._tabs:
                self._tabs[client.client_id] = tab
                return
        # The tab disconnected while it was being built.
        session.close()

    def _disconnect(self, client: viser.ClientHandle) -> None:
        with self._lock:
            tab = self._tabs.pop(client.client_id, None)
        if tab is not None:
            tab.disconnect()

    def _run(self) -> None:
        period = 1.0 / VIEW_RATE_HZ
        deadline = time.perf_counter()
        while not self._stop.is_set():
            with self._lock:
                tabs = [tab for tab in self._tabs.values() if tab is not None and not tab.ended]
            for tab in tabs:
                try:
                    tab.refresh()
                except Exception:
                    log.exception("drawing the tab of session %s failed", tab.session.id)
            deadline = max(deadline + period, time.perf_counter())
            self._stop.wait(deadline - time.perf_counter())
