"""The live web view: one viser server per role, one page per connected browser.

`WebView(role=...)` serves either the pilot's page (video, 3D, panels, controls) or the supervisor's
(the same without any control). Every page is built from client-scoped viser elements, so a page
that has not yet given the token (when the view listens beyond 127.0.0.1) receives nothing but the
token prompt, and each page keeps its own selection. `render(ViewState)` is called at a steady rate
by the web stage; it draws the overlays once per (frame, selection), encodes the JPEG once, and
pushes only what changed.

Clicks become `fusion.types.Intent`s given to `emit`; this package never talks to the vehicle.
Only the pilot page holding control (`ui.roles.ControlLease`, shared by both views) gets its intents
through: `WebView.submit` decides server-side for every click, whatever the page shows; a refusal is
logged (logger "ui.control") and told to the page.

Pop-ups (new alerts, control changes, refusals) are drawn in the video panel under the video, never
as viser notifications: those sit at the top of the canvas and cover the right panel's tabs on a
1280-px screen.
"""
from __future__ import annotations

import dataclasses
import logging
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from fusion.geodesy import enu_to_geo
from fusion.types import Alert, Frame, GeoPoint, Intent, VehicleState
from ui import panels
from ui.controls import Controls
from ui.gamepad import GamepadLine, StickLink
from ui.model import PersonRow
from ui.vehicle_panel import VehiclePanel
from ui.roles import ControlLease, Presence, Role, check_exposure, token_matches
from ui.hud import HudModel, hud_html
from ui.map import MapLayer
from ui.mission_panel import MissionEditor
from ui.map_panel import MapPanel
from ui.scene import SceneInput, SceneView
from ui.tls import TlsFiles, TlsFront
from ui.video_link import VideoLine, VideoLink

log = logging.getLogger("ui.web")
audit = logging.getLogger("ui.control")  # who holds control, what was refused: the audit trail

Emit = Callable[[Intent], None]


@dataclass
class ViewState:
    """One snapshot of what every page shows (built by the web stage from the station's state)."""

    now_s: float = 0.0  # station clock
    wall_offset_s: float = 0.0  # wall clock = station clock + this
    vehicle: VehicleState = field(default_factory=VehicleState)
    frame: Frame | None = None
    rows: Sequence[PersonRow] = ()
    alerts: Sequence[Alert] = ()
    video_fps: float = 0.0
    watches_online: tuple[int, int] = (0, 0)
    scene: SceneInput = field(default_factory=SceneInput)
    origin: GeoPoint | None = None  # mission origin, for point-at targets in lat/lon
    hud: str = ""
    overlay_key: int = 0  # changes when what is drawn on the frame changes (people, tags, postures)


class FrameEncoder:
    """Overlays + JPEG for one frame, cached per (frame, selection) and shared by every page."""

    def __init__(self, *, width_px: int = 800, quality: int = 75) -> None:
        self.width_px = width_px
        self.quality = quality
        self._lock = threading.Lock()
        self._key: object = None
        self._cache: dict[str | None, bytes] = {}
        self._placeholder: bytes | None = None
        self.encoded = 0
        self.on_encoded: Callable[[int, float], None] | None = None  # (frame seq, wall time): for benchmarks

    def jpeg(self, vs: ViewState, selected: str | None) -> bytes:
        from ui import overlay

        frame = vs.frame
        if frame is None:
            return self.placeholder()
        key = (id(frame), frame.seq, vs.overlay_key)
        with self._lock:
            if key != self._key:
                self._key, self._cache = key, {}
            if selected in self._cache:
                return self._cache[selected]
        img, scale = overlay.fit_width(frame.image, self.width_px)
        overlay.draw_people(img, vs.rows, scale_xy=scale, selected=selected)
        if vs.hud:
            overlay.draw_hud(img, vs.hud)
        data = overlay.encode_jpeg(img, self.quality, comment=f"aerotag seq={frame.seq}".encode())
        with self._lock:
            if key == self._key:
                self._cache[selected] = data
            self.encoded += 1
        if self.on_encoded is not None:
            self.on_encoded(frame.seq, time.time())
        return data

    def placeholder(self) -> bytes:
        if self._placeholder is None:
            import cv2

            from ui import overlay

            img = np.full((360, 640, 3), 40, np.uint8)
            cv2.putText(img, "NO VIDEO", (220, 190), cv2.FONT_HERSHEY_SIMPLEX, 1.2, (200, 200, 200), 2, cv2.LINE_AA)
            self._placeholder = overlay.encode_jpeg(img, 80, comment=b"aerotag seq=-1")
        return self._placeholder


def _remote_address(server, client_id: int, tls=None) -> str:
    """The browser's address (viser 1.1 keeps the raw websocket per client id; behind the TLS front,
    the front knows which loopback port carries which browser)."""
    try:
        conn = server._websock_server._live_connections[client_id]
        host, port = conn.remote_address[:2]
        if tls is not None:
            return tls.peer_of(int(port)) or f"{host}:{port}"
        return f"{host}:{port}"
    except Exception:  # a viser without that attribute: still list the visitor
        return "unknown"


class WebView:
    def __init__(self, *, role: Role = "pilot", host: str = "127.0.0.1", port: int = 8080, token: str = "",
                 emit: Emit | None = None, presence: Presence | None = None,
                 encoder: FrameEncoder | None = None, title: str = "AeroTag",
                 scene_hz: float = 1.0, control: ControlLease | None = None,
                 tls: TlsFiles | None = None, on_audit: Callable[[str], None] | None = None,
                 map_layer: MapLayer | None = None, plans_dir: str | Path = "missions/plans",
                 gamepad_port: int = 0, video_link: bool = True, video_port: int = 0) -> None:
        if role not in ("pilot", "supervisor"):
            raise ValueError(f"unknown role {role!r} (known: pilot, supervisor)")
        self.role: Role = role
        self.host = host
        self.requested_port = port
        self.token = token
        self.needs_token = check_exposure(host, token)
        self.emit: Emit = emit or (lambda _i: None)
        self.presence = presence or Presence()
        self.control = control or ControlLease()  # share one between the pilot's and the supervisor's view
        # a supervisor view without a pilot view beside it (review, watch floor) has no control to show
        self.shows_control = role == "pilot" or control is not None
        self.following: str | None = None  # the person the last follow intent sent is following
        self.vehicle_board = None  # gcs.vehicle_board.VehicleBoard, set by the station that wires this view
        self.encoder = encoder or FrameEncoder()
        self.title = title
        self.scene_period_s = 1.0 / scene_hz if scene_hz > 0 else Page.SCENE_PERIOD_S
        self.pages: dict[int, Page] = {}
        self._gone: set[int] = set()  # clients that disconnected (viser never reuses an id)
        self._lock = threading.Lock()
        self._state = ViewState()
        self.server = None
        self.tls = tls
        self.map_layer = map_layer or MapLayer()  # the offline map under every page (ui/map.py)
        self.plans_dir = Path(plans_dir)  # the Mission tab's .plan files (ui/mission_panel.py)
        self.hud_model = HudModel()
        self.hud_values = self.hud_model.update(VehicleState(), 0.0)
        self._front: TlsFront | None = None
        self.sticks: StickLink | None = None  # the pilot pages' gamepads (ui/gamepad.py)
        self.gamepad_port = gamepad_port
        # the pages' video off their main thread (ui/video_link.py); without it, viser's image only
        self.video_link_wanted, self.video_port = video_link, video_port
        self.video_link: VideoLink | None = None
        # control changes and refusals, as one line each, for the mission recording (web stage)
        self.on_audit = on_audit

    def audit(self, level: int, msg: str, *args) -> None:
        audit.log(level, msg, *args)
        if self.on_audit is not None:
            try:
                self.on_audit(msg % args if args else msg)
            except Exception:
                log.exception("recording an audit line failed")

    # -------------------------------------------------------------- life cycle

    def start(self) -> "WebView":
        import viser

        front_ctx = self.tls.context() if self.tls is not None else None  # a bad certificate fails first
        if front_ctx is not None:  # viser only on loopback; the TLS front listens where asked
            server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
        else:
            server = viser.ViserServer(host=self.host, port=self.requested_port, verbose=False)
        # Never the share tunnel: hide its button and refuse the request should a page send one anyway.
        server.request_share_url = self._refuse_share  # type: ignore[method-assign]
        server.gui.configure_theme(show_share_button=False, control_width="large", show_logo=False,
                                   brand_color=(0, 120, 170))
        server.gui.set_panel_label(f"{self.title} — {self.role}")
        server.scene.set_up_direction("+z")
        # Without a GPU (software WebGL) every 3D frame blocks the page's main thread, the video's, until
        # it is drawn: no image-based lighting (its PMREM passes and fade-in frames at start-up) and
        # no shadow passes (three cascades, each a render of the scene, every frame).
        server.scene.configure_environment_map(hdri=None)
        server.scene.configure_default_lights(enabled=True, cast_shadow=False)
        server.on_client_connect(self._on_connect)
        server.on_client_disconnect(self._on_disconnect)
        self.server = server
        if self.tls is not None:
            try:
                self._front = TlsFront(self.tls, self.host, self.requested_port, int(server.get_port())).start()
            except BaseException:
                server.stop()
                self.server = None
                raise
        if self.role == "pilot":
            try:
                self.sticks = StickLink(self.host, ssl_context=front_ctx, port=self.gamepad_port).start()
            except BaseException:
                self.stop()
                raise
        if self.video_link_wanted:
            try:
                self.video_link = VideoLink(self.host, ssl_context=front_ctx, port=self.video_port).start()
            except OSError as e:  # the pages still get their video, through viser's image
                log.warning("%s view: %s; the video goes through viser's image only", self.role, e)
        if self.requested_port and self.port != self.requested_port:
            log.warning("port %d was busy: the %s view is on %d", self.requested_port, self.role, self.port)
        log.info("%s view on %s%s", self.role, self.url, " (token required)" if self.needs_token else "")
        return self

    def stop(self) -> None:
        if self.video_link is not None:
            self.video_link.stop()
            self.video_link = None
        if self.sticks is not None:
            self.sticks.stop()
            self.sticks = None
        if self._front is not None:
            self._front.stop()
            self._front = None
        if self.server is not None:
            self.server.stop()
            self.server = None

    @property
    def port(self) -> int:
        if self._front is not None:
            return self._front.port
        return int(self.server.get_port()) if self.server is not None else self.requested_port

    @property
    def url(self) -> str:
        host = self.host if self.host not in ("0.0.0.0", "::") else "127.0.0.1"
        return f"{'https' if self.tls is not None else 'http'}://{host}:{self.port}/"

    def _refuse_share(self, *_a, **_k) -> None:
        log.warning("a share-tunnel request was refused: AeroTag never exposes the view through viser's tunnel")
        return None

    # -------------------------------------------------------------- clients

    def _on_connect(self, client) -> None:
        address = _remote_address(self.server, client.client_id, self._front)
        self.presence.join(self.role, client.client_id, address, authorised=not self.needs_token)
        log.info("%s page connected from %s (client %d)", self.role, address, client.client_id)
        if self.needs_token:
            self._ask_token(client, address)
        else:
            self._open_page(client, address)

    def _on_disconnect(self, client) -> None:
        self.presence.leave(self.role, client.client_id)
        with self._lock:
            page = self.pages.pop(client.client_id, None)
            self._gone.add(client.client_id)  # a page still being built for it never opens
        if page is not None:
            self._close_page(page)
        log.info("%s page disconnected (client %d)", self.role, client.client_id)
        if self.role == "pilot" and self.control.release(client.client_id):
            self.audit(logging.WARNING, "control: %s disconnected; control is free (not passed on to an open page: "
                          "the next pilot page to connect, or one that presses Take control, gets it)",
                          f"pilot@{page.address}" if page else f"client {client.client_id}")

    @staticmethod
    def _close_page(page: "Page") -> None:
        page.closed = True  # its buttons' late callbacks are refused
        if page.gamepad is not None:
            page.gamepad.close()
        if page.video_line is not None:
            page.video_line.close()

    def _ask_token(self, client, address: str) -> None:
        modal = client.gui.add_modal("AeroTag: token required")
        with modal:
            client.gui.add_markdown("This station's view is reachable from the network. Enter the access token.")
            text = client.gui.add_text("Token", initial_value="")
            go = client.gui.add_button("Enter")
        tries = {"n": 0}

        @go.on_click
        def _(_e) -> None:
            if token_matches(text.value, self.token):
                modal.close()
                self.presence.authorise(self.role, client.client_id)
                log.info("%s page from %s authorised", self.role, address)
                self._open_page(client, address)
                return
            tries["n"] += 1
            self.audit(logging.WARNING, "access: REFUSED %s page from %s: wrong token (%d tries)",
                       self.role, address, tries["n"])
            text.value = ""
            client.add_notification("Wrong token", "Access refused.", color="red", auto_close_seconds=4.0)
            if tries["n"] >= 5:
                self.audit(logging.WARNING, "access: closing %s page from %s after 5 wrong tokens", self.role, address)
                import asyncio

                conn = self.server._websock_server._live_connections.get(client.client_id)
                if conn is not None:
                    asyncio.run_coroutine_threadsafe(conn.close(), self.server.get_event_loop())

    def _open_page(self, client, address: str) -> None:
        # The page's buttons work from the moment the browser has them, before the constructor
        # returns: so a page is open (`submit` asks `page.closed`) from its first line, and the first
        # pilot page claims free control before it is built, not after.
        cid = client.client_id
        claimed = self.role == "pilot" and self.control.holder is None and self.control.claim_if_free(cid, address)
        try:
            page = Page(self, client, address)
        except BaseException:
            if claimed:
                self.control.release(cid)
            raise
        with self._lock:
            gone = cid in self._gone  # it disconnected while its page was being built
            if not gone:
                self.pages[cid] = page
            state = self._state
        if gone:
            self._close_page(page)
            if claimed:
                self.control.release(cid)
            return
        if claimed:
            self.audit(logging.INFO, "control: pilot@%s holds control (first pilot page while control was free)", address)
        page.render(state, force=True)

    # -------------------------------------------------------------- control

    def submit(self, page: "Page", intent: Intent) -> bool:
        """Publish a pilot page's intent if its page may send it (decided here, never by the page)."""
        who = f"{self.role}@{page.address}"
        if self.role != "pilot" or page.closed:
            self.audit(logging.WARNING, "control: REFUSED %s from %s: not an open pilot page", intent.name, who)
            return False
        d = self.control.decide(page.client.client_id, intent.name)
        if not d.allowed:
            self.audit(logging.WARNING, "control: REFUSED %s %s from %s: %s", intent.name, intent.args, who, d.reason)
            page.popup("Refused", f"{intent.name.replace('_', ' ')}: {d.reason}.", "warning", 8.0)
            return False
        if intent.name == "follow":  # what the drone follows, for the page that gets control next
            self.following = intent.args.get("key") or intent.args.get("track_id")
        if d.override:
            self.audit(logging.WARNING, "control: emergency %s from %s, sent: %s", intent.name, who, d.reason)
            holder = self.control.holder
            hpage = self.pages.get(holder.client_id) if holder is not None else None
            if hpage is not None:
                hpage.popup("Emergency command", f"{who} sent {intent.name.upper()} (it does not hold control).",
                            "critical", 30.0)
        self.emit(intent)
        return True

    def take_control(self, page: "Page") -> None:
        if self.role != "pilot" or page.closed:
            return
        if self.control.holds(page.client.client_id):
            return
        prev = self.control.take(page.client.client_id, page.address)
        if prev is None:
            self.audit(logging.WARNING, "control: pilot@%s took control (it was free)", page.address)
            return
        self.audit(logging.WARNING, "control: pilot@%s took control from %s", page.address, prev.label)
        ppage = self.pages.get(prev.client_id)
        if ppage is not None:
            ppage.popup("Control taken", f"pilot@{page.address} took control at "
                        f"{time.strftime('%H:%M:%S')}: this page is read-only now.", "critical", None)

    # -------------------------------------------------------------- rendering

    def render(self, vs: ViewState) -> None:
        """Push `vs` to every page (call from one thread at a steady rate)."""
        # RADIO_STATUS's RSSI, where the vehicle link reports it
        self.hud_values = self.hud_model.update(vs.vehicle, vs.now_s, getattr(vs.vehicle, "radio_rssi_pct", float("nan")))
        with self._lock:
            self._state = vs
            pages = list(self.pages.values())
        for page in pages:
            try:
                page.render(vs)
            except Exception:
                log.exception("rendering the %s page of client %d failed", self.role, page.client.client_id)

    @property
    def state(self) -> ViewState:
        with self._lock:
            return self._state


class Page:
    """One browser's page: its panels, scene, selection, and (pilot) controls."""

    # panel refreshes are DOM work on the browser's main thread, which the video needs too
    TELEMETRY_PERIOD_S = 0.5
    PEOPLE_PERIOD_S = 0.5
    # Each scene change makes the browser render continuously for 250 ms (viser's settle window); with
    # software WebGL that starves the video, so the 3D map updates once a second unless told otherwise.
    SCENE_PERIOD_S = 1.0
    MAX_ACK_BUTTONS = 6

    def __init__(self, view: WebView, client, address: str) -> None:
        self.view = view
        self.client = client
        self.address = address
        self.closed = False  # set when its browser disconnects (WebView._on_disconnect)
        self.selected: str | None = None
        self._selected_watch: str | None = None
        self._render_lock = threading.Lock()
        self._last: dict[str, float] = {}
        self._html: dict[str, str] = {}
        self._seen_alert_id = max((a.id for a in view.state.alerts), default=0)
        self._ack_buttons: dict[int, object] = {}
        self._popups: list[panels.Popup] = []
        self._popup_lock = threading.Lock()
        self._popup_seq = 0
        self._control_version = -1
        self._had_holder = False
        self._take_modal = None
        self._presence_version: tuple[int, int] | None = None
        self._options: tuple[str, ...] = ()
        gui = client.gui
        pilot = view.role == "pilot"

        client.camera.position = (0.0, -45.0, 40.0)
        client.camera.look_at = (0.0, 0.0, 0.0)
        client.camera.up_direction = (0.0, 0.0, 1.0)
        self.scene = SceneView(client.scene, on_select=self.select)
        self._draw_scene_first()

        self.video_panel = gui.add_panel()
        with self.video_panel.add_tab("Video"):
            self.control_line = gui.add_html("")
            self.take = None  # a supervisor's page has no way to ask for control at all
            if pilot:
                self.take = gui.add_button("Take control", color="orange", visible=False,
                                           hint="command the drone from this page (the page in control becomes read-only)")
                self.take.on_click(lambda _e: self._take_clicked())
            self.gamepad = GamepadLine(view, self, gui, view.sticks) if pilot and view.sticks else None
            # the worker's canvas, above viser's image (which is the video until the worker draws)
            self.video_line = VideoLine(gui, view.video_link) if view.video_link is not None else None
            self.video = gui.add_image(np.zeros((36, 64, 3), np.uint8), label=None, format="jpeg")
            self.video._data = view.encoder.placeholder()
            self._viser_video = True  # the viser image is shown and kept current
            self.hud_panel = gui.add_html("")  # ui/hud.py: attitude, vertical speed, home, time, GPS, RSSI, battery
            # the pop-ups: here, under the video the pilot watches, never over the panels' tabs
            self.popups = gui.add_html("")
            self.hide_popups = gui.add_button("Hide pop-ups", color="gray", visible=False)
            self.hide_popups.on_click(lambda _e: self.clear_popups())
            self.pick = gui.add_dropdown("Select person", options=("none",), initial_value="none")
            self.pick.on_update(lambda _e: self._picked())
            self.people = gui.add_html("")
        self.video_panel.dock_left()
        self.video_panel.set_width(660)

        gui.main_panel.dock_right()
        gui.main_panel.set_width(380)
        tabs = gui.add_tab_group()
        with tabs.add_tab("Status"):
            gui.add_html(f"<div data-aerotag='role' style='font-size:12px'>You are the <b>{view.role}</b>"
                         + ("" if pilot else " (read-only: no controls)") + "</div>")
            self.telemetry = gui.add_html("")
            self.live_3d = gui.add_checkbox("Live 3D map", initial_value=True,
                                            hint="untick on a slow computer: the video keeps its frame rate")
            gui.add_markdown("**Connected**")
            self.who = gui.add_html("")
        with tabs.add_tab("Alerts"):
            self.alert_buttons = gui.add_folder("Acknowledge") if pilot else None
            if self.alert_buttons is not None:
                with self.alert_buttons:
                    ack_all = gui.add_button("Acknowledge all open alerts")
                    ack_all.on_click(lambda _e: self._ack_all())
                    self._ack_all_button = ack_all
            self.alerts = gui.add_html("")
        self.mission: MissionEditor | None = None
        with tabs.add_tab("Map"):
            self.map = MapPanel(self, gui, view.map_layer, pilot=pilot,
                                submit=(lambda i: self._map_intent(i)) if pilot else None)
            if pilot:  # under the map it edits (a sixth tab would not fit a 380 px panel's tab strip)
                with gui.add_folder("Mission editor", expand_by_default=False):
                    self.mission = MissionEditor(self, gui, folder=view.plans_dir,
                                                 submit=lambda i: view.submit(self, i))
        self.controls: Controls | None = None
        self.vehicle_panel: VehiclePanel | None = None
        if pilot:
            with tabs.add_tab("Controls"):
                self.controls = Controls(gui, emit=lambda i: view.submit(self, i), origin=f"pilot@{address}",
                                         selected=lambda: self.selected, target_of=self.target_of,
                                         notify=self._notify, stable_key=self.stable_key)
            with tabs.add_tab("Vehicle"):
                self.vehicle_panel = VehiclePanel(
                    gui, emit=lambda i: view.submit(self, i), origin=f"pilot@{address}",
                    board=lambda: view.vehicle_board, notify=self._notify,
                    download=lambda name, data: client.send_file_download(name, data, save_immediately=True))

    # the longest the panels wait for the browser's first 3D frame (a hidden tab draws none; a browser
    # on a loaded machine may take longer, and then the panels come anyway)
    FIRST_SCENE_TIMEOUT_S = 5.0

    def _draw_scene_first(self) -> None:
        """Put the 3D scene on the page and wait for the browser to draw it once, before any panel.

        Without a GPU the first draw of each kind of node (grid, box, label, line, image) compiles its
        shaders in software, holding the page's main thread for seconds. Done after the panels, that
        froze the video just as it started; done first, only the empty page waits. A placeholder
        ground image compiles the textured ground's shader; the map worker replaces it."""
        self.scene.update(dataclasses.replace(self.view.state.scene, selected=None))
        self.client.scene.add_image("/map/ground", np.full((2, 2, 3), 200, np.uint8), 0.01, 0.01,
                                    format="jpeg", position=(0.0, 0.0, -0.05), cast_shadow=False,
                                    receive_shadow=False)
        try:
            self.client.get_render(36, 64, timeout=self.FIRST_SCENE_TIMEOUT_S)
        except Exception as e:  # a page that renders nothing (hidden tab): the panels come anyway
            log.info("%s page %d: no first 3D frame (%s); sending the panels", self.view.role,
                     self.client.client_id, type(e).__name__)

    def _map_intent(self, intent: Intent) -> bool:
        ok = self.view.submit(self, intent)
        if ok and intent.name == "add_waypoint" and self.mission is not None:
            self.mission.add_from_map(intent.args)
        return ok

    # -------------------------------------------------------------- selection

    def select(self, key: str | None) -> None:
        self.selected = key if key not in (None, "none") else None
        self._remember_wearer()
        label = self._option_for(self.selected)
        if label and self.pick.value != label:
            self.pick.value = label

    def _option_for(self, key: str | None) -> str | None:
        if key is None:
            return "none"
        for opt in self._options:
            if opt.split(" — ")[0] == key:
                return opt
        return None

    def _picked(self) -> None:
        value = self.pick.value
        self.selected = None if value == "none" else value.split(" — ")[0]
        self._remember_wearer()

    def _remember_wearer(self) -> None:
        self._selected_watch = None
        for r in self._rows():
            if r.key == self.selected and r.watch_id and r.state != "unknown":
                self._selected_watch = r.watch_id

    def _follow_selection(self, rows: Sequence[PersonRow]) -> None:
        """Keep the selection on the same wearer when the tracker gives them a new id (or they leave view)."""
        if self.selected is None or any(r.key == self.selected for r in rows):
            return
        wid = self._selected_watch
        self.selected = next((r.key for r in rows if wid and r.watch_id == wid), None)

    def _rows(self) -> Sequence[PersonRow]:
        return self.view.state.rows

    def stable_key(self, key: str) -> str:
        for r in self._rows():
            if r.key == key and r.watch_id and r.state == "tagged":
                return f"watch:{r.watch_id}"
        return key

    def target_of(self, key: str) -> dict | None:
        """Ground target of a person (by track id or "watch:<id>") as point_at Intent args."""
        vs = self.view.state
        row = None
        for r in vs.rows:
            if r.key == key or (key.startswith("watch:") and r.watch_id == key[6:] and r.track_id):
                row = r
                break
        if row is None or row.ground_en_m is None or not all(np.isfinite(row.ground_en_m)):
            return None
        e, n = float(row.ground_en_m[0]), float(row.ground_en_m[1])
        args: dict = {"track_id": row.track_id, "watch_id": row.watch_id, "east_m": e, "north_m": n}
        if vs.origin is not None:
            g = enu_to_geo(vs.origin, e, n)
            args.update(latitude_deg=g.latitude_deg, longitude_deg=g.longitude_deg,
                        absolute_altitude_m=g.absolute_altitude_m)
        return args

    def _notify(self, title: str, body: str) -> None:
        self.popup(title, body, "warning", 5.0)

    # -------------------------------------------------------------- pop-ups

    MAX_POPUPS = 3

    def popup(self, title: str, body: str, severity: str = "info", seconds: float | None = 6.0,
              *, alert_id: int | None = None) -> None:
        """Show a message in this page's pop-up strip (thread-safe); None seconds = until hidden."""
        with self._popup_lock:
            self._popup_seq += 1
            until = None if seconds is None else time.monotonic() + seconds
            self._popups.append(panels.Popup(self._popup_seq, title, body, severity, until, alert_id))
            del self._popups[:-self.MAX_POPUPS]  # never a wall of pop-ups

    def clear_popups(self) -> None:
        with self._popup_lock:
            self._popups.clear()

    def _live_popups(self, alerts: Sequence[Alert]) -> list[panels.Popup]:
        with self._popup_lock:
            self._popups = panels.live_popups(self._popups, alerts, time.monotonic())
            return list(self._popups)

    # -------------------------------------------------------------- control

    def _take_clicked(self) -> None:
        holder = self.view.control.holder
        if holder is None:
            self.view.take_control(self)
            return
        if holder.client_id == self.client.client_id:
            return
        if self._take_modal is not None and not self._take_modal.closed:
            self._take_modal.close()
        gui = self.client.gui
        modal = gui.add_modal("Confirm: Take control")
        self._take_modal = modal
        with modal:
            gui.add_markdown(f"**{holder.label}** is in control. Take control from them? "
                             "Their page becomes read-only and is told.")
            yes = gui.add_button("Yes, take control", color="red")
            no = gui.add_button("Cancel")

        @yes.on_click
        def _(_e) -> None:
            if not modal.closed:
                modal.close()
            self.view.take_control(self)

        @no.on_click
        def _(_e) -> None:
            if not modal.closed:
                modal.close()

    def _update_control(self) -> None:
        lease = self.view.control
        if lease.version == self._control_version:
            return
        self._control_version = lease.version
        holder = lease.holder
        mine = holder is not None and holder.client_id == self.client.client_id and self.view.role == "pilot"
        if self.view.shows_control:
            self._set_html("control", self.control_line, panels.control_html(
                holder, mine=mine, role=self.view.role, wall_now_s=time.time()))
        if self.take is None:
            return
        self.take.visible = not mine
        if self.vehicle_panel is not None:
            self.vehicle_panel.set_in_control(mine)
        if self.controls is not None:
            self.controls.set_in_control(mine)
            if self.controls.following != self.view.following:
                self.controls.show_following(self.view.following)  # the new holder can stop it
        if self.alert_buttons is not None:
            for b in list(self._ack_buttons.values()) + [self._ack_all_button]:
                b.disabled = not mine
        if holder is None and self._had_holder:
            self.popup("Control is free", f"the pilot in control left at {time.strftime('%H:%M:%S')}: "
                       "press Take control to command the drone.", "critical", None)
        self._had_holder = holder is not None

    # -------------------------------------------------------------- alerts

    def _ack(self, alert_id: int) -> bool:
        return self.view.submit(self, Intent("ack_alert", {"id": alert_id}, origin=f"{self.view.role}@{self.address}"))

    def _ack_all(self) -> None:
        for a in self.view.state.alerts:
            if a.acknowledged_s is None and not self._ack(a.id):
                break  # refused: said once

    def _update_ack_buttons(self, alerts: Sequence[Alert]) -> None:
        if self.alert_buttons is None:
            return
        open_alerts = sorted((a for a in alerts if a.acknowledged_s is None), key=lambda a: -a.t_s)
        wanted = {a.id: a for a in open_alerts[:self.MAX_ACK_BUTTONS]}
        for aid in list(self._ack_buttons):
            if aid not in wanted:
                self._ack_buttons.pop(aid).remove()
        gui = self.client.gui
        for aid, a in wanted.items():
            if aid in self._ack_buttons:
                continue
            with self.alert_buttons:
                b = gui.add_button(f"Acknowledge #{aid} {a.kind.replace('_', ' ')}",
                                   color="red" if a.severity == "critical" else "orange")
            b.on_click(lambda _e, aid=aid: self._ack(aid))
            b.disabled = not self.view.control.holds(self.client.client_id)
            self._ack_buttons[aid] = b

    def _announce_new_alerts(self, alerts: Sequence[Alert]) -> None:
        new = [a for a in alerts if a.id > self._seen_alert_id and a.acknowledged_s is None]
        for a in sorted(new, key=lambda a: a.id)[-self.MAX_POPUPS:]:
            # critical ones until acknowledged (or hidden), others 6 s; all stay in the Alerts list
            self.popup(f"{a.kind.replace('_', ' ').upper()} (#{a.id})", a.message, a.severity,
                       None if a.severity == "critical" else 6.0, alert_id=a.id)
        if alerts:
            self._seen_alert_id = max(self._seen_alert_id, max(a.id for a in alerts))

    # -------------------------------------------------------------- render

    def _due(self, what: str, period_s: float, force: bool) -> bool:
        now = time.monotonic()
        if force or now - self._last.get(what, -1e9) >= period_s:
            self._last[what] = now
            return True
        return False

    def _set_html(self, name: str, handle, content: str) -> None:
        if self._html.get(name) != content:
            self._html[name] = content
            handle.content = content

    def render(self, vs: ViewState, *, force: bool = False) -> None:
        # the stage's thread and viser's (first render on connect) may both get here
        with self._render_lock:
            self._render(vs, force)

    def _render(self, vs: ViewState, force: bool) -> None:
        self._follow_selection(vs.rows)
        # drawn and encoded before the atomic block: while it is open viser sends this client nothing
        data = self.view.encoder.jpeg(vs, self.selected)
        if self.video_line is not None:
            self.video_line.push(data)
        viser_video = self.video_line is None or not self.video_line.drawing
        with self.client.atomic():
            if viser_video != self._viser_video:
                self._viser_video = viser_video
                self.video.visible = viser_video
            if viser_video and self.video._data is not data:
                self.video._data = data
            if self._due("telemetry", self.TELEMETRY_PERIOD_S, force):
                age = None if vs.frame is None else vs.now_s - vs.frame.arrival_s
                self._set_html("telemetry", self.telemetry, panels.telemetry_html(
                    vs.vehicle, video_fps=vs.video_fps, watches_online=vs.watches_online, frame_age_s=age))
                self._set_html("hud", self.hud_panel, hud_html(self.view.hud_values))
            if self._due("people", self.PEOPLE_PERIOD_S, force):
                self._set_html("people", self.people, panels.people_html(vs.rows, now_s=vs.now_s,
                                                                          selected=self.selected))
                options = ("none",) + tuple(f"{r.key} — {r.label}" for r in vs.rows)
                if options != self._options:
                    self._options = options
                    current = self._option_for(self.selected) or "none"
                    self.pick.options = options
                    if self.pick.value != current:
                        self.pick.value = current
            self._set_html("alerts", self.alerts, panels.alerts_html(vs.alerts, now_s=vs.now_s,
                                                                      wall_offset_s=vs.wall_offset_s))
            self._update_control()
            if self.vehicle_panel is not None:
                self.vehicle_panel.refresh()
            self._update_ack_buttons(vs.alerts)
            self._announce_new_alerts(vs.alerts)
            shown = self._live_popups(vs.alerts)
            self._set_html("popups", self.popups, panels.popups_html(shown))
            if self.hide_popups.visible != bool(shown):
                self.hide_popups.visible = bool(shown)
            versions = (self.view.presence.version, self.view.control.version)
            if versions != self._presence_version or force:
                self._presence_version = versions
                visitors = self.view.presence.visitors()
                holder = self.view.control.holder if self.view.shows_control else None
                self._set_html("who", self.who, panels.presence_html(
                    visitors, me=(self.view.role, self.client.client_id),
                    in_control=holder.client_id if holder is not None else None))
            if self.live_3d.value and self._due("scene", self.view.scene_period_s, force):
                self.scene.update(dataclasses.replace(vs.scene, selected=self.selected))
        self.map.render(vs, force=force)  # drawn on the map worker, never on the video's way
