"""The pilot page's Vehicle tab: flight mode, altitude, speed, camera, geofence, parameters.

Like ui.controls, nothing here touches the vehicle: each action becomes an Intent handed to `emit`
(the web view checks control before publishing it). What a pilot might regret (a mode change other
than the safe ones, an altitude change, a parameter edit, an import, a geofence upload) asks first;
Hold/RTL/Land as modes, speed, camera and reading parameters act on one click. The tab shows the
outcome of this page's commands and what the vehicle reports by itself (each photo taken and where;
the board the station gives: gcs/vehicle_board.py), the camera's recording status, and the
vehicle's parameters as last read.
"""
from __future__ import annotations

import html
from collections.abc import Callable

from fusion.types import Intent

SAFE_MODES = frozenset({"HOLD", "RTL", "LAND", "LOITER", "BRAKE", "POSHOLD", "SMART_RTL"})
MAX_PARAM_ROWS = 40


class VehiclePanel:
    def __init__(self, gui, *, emit: Callable[[Intent], None], origin: str, board: Callable[[], object],
                 notify: Callable[[str, str], None], download: Callable[[str, bytes], None]) -> None:
        self.gui = gui
        self._emit = emit
        self.origin = origin
        self._board = board
        self._notify = notify
        self._download = download
        self._modal = None
        self._version = -1
        self._params: dict = {}
        self.buttons: dict[str, object] = {}
        self.inputs: list = []
        with gui.add_folder("Flight mode"):
            self.mode = gui.add_dropdown("Mode", options=("HOLD",), initial_value="HOLD")
            self._button("set_mode", "Set mode", lambda: self._mode_clicked())
        with gui.add_folder("Altitude and speed"):
            self.altitude = gui.add_number("Altitude (m)", initial_value=20.0, min=1.0, max=500.0, step=0.5,
                                           hint="above home")
            self._button("set_altitude", "Change altitude", lambda: self.ask(
                "Change altitude", f"Climb or descend to **{float(self.altitude.value):.1f} m** above home here?",
                "set_altitude", altitude_m=float(self.altitude.value)))
            self.speed = gui.add_number("Speed (m/s)", initial_value=5.0, min=0.5, max=30.0, step=0.5)
            self._button("set_speed", "Set speed", lambda: self.send("set_speed", speed_m_s=float(self.speed.value)))
        with gui.add_folder("Camera"):
            self._button("photo", "Take photo", lambda: self.send("photo"))
            self._button("video_start", "Start video", lambda: self.send("video_start"), color="red")
            self._button("video_stop", "Stop video", lambda: self.send("video_stop"))
            self.camera_status = gui.add_html("")
        with gui.add_folder("Geofence"):
            self._button("fence_upload", "Upload plan's geofence", lambda: self.ask(
                "Upload geofence", "Upload the plan's geofence and rally points? The vehicle enforces them "
                "from now on (GF_ACTION).", "fence_upload"))
            self._button("fence_download", "Download geofence", lambda: self.send("fence_download"))
        with gui.add_folder("Parameters"):
            self._button("params_refresh", "Read parameters", lambda: self.send("params_refresh"))
            self.search = gui.add_text("Search", initial_value="")
            self.search.on_update(lambda _e: self._show_params())
            self.table = gui.add_html("")
            self.p_name = gui.add_text("Name", initial_value="")
            self.p_value = gui.add_text("Value", initial_value="")
            self._button("param_set", "Set parameter", lambda: self._param_clicked())
            self.p_file = gui.add_text("Import .params", initial_value="", multiline=True,
                                       hint="paste a QGroundControl or Mission Planner parameter file")
            self._button("params_import", "Import", lambda: self._import_clicked())
            self._button("params_export", "Export .params", lambda: self._export())
        self.feedback = gui.add_html("")
        self.inputs = [self.mode, self.altitude, self.speed, self.p_name, self.p_value, self.p_file]

    def _button(self, key: str, label: str, fn, color: str | None = None) -> None:
        b = self.gui.add_button(label, color=color)
        b.on_click(lambda _e: fn())
        self.buttons[key] = b

    # ------------------------------------------------------------ sending

    def send(self, intent_name: str, /, **args) -> Intent:
        intent = Intent(intent_name, dict(args), origin=self.origin)
        self._emit(intent)
        return intent

    def ask(self, title: str, question: str, intent: str, /, **args) -> None:
        if self._modal is not None and not self._modal.closed:
            self._modal.close()
        modal = self._modal = self.gui.add_modal(f"Confirm: {title}")
        with modal:
            self.gui.add_markdown(question)
            yes = self.gui.add_button(f"Yes, {title.lower()}", color="red")
            no = self.gui.add_button("Cancel")

            @yes.on_click
            def _(_e) -> None:
                modal.close()
                self.send(intent, **args)

            @no.on_click
            def _(_e) -> None:
                modal.close()

    def _mode_clicked(self) -> None:
        mode = str(self.mode.value)
        if mode in SAFE_MODES:
            self.send("set_mode", mode=mode)
        else:
            self.ask(f"Mode {mode}", f"Switch the flight mode to **{html.escape(mode)}**?", "set_mode", mode=mode)

    def _param_clicked(self) -> None:
        name, text = str(self.p_name.value).strip(), str(self.p_value.value).strip()
        try:
            value = float(text)
        except ValueError:
            self._notify("Parameter not set", f"'{text}' is not a number.")
            return
        old = self._params.get(name)
        if self._params and old is None:
            self._notify("Parameter not set", f"the vehicle has no parameter '{name}'.")
            return
        was = f" from {old.value:g}" if old is not None else ""
        self.ask(f"Set {name}", f"Set **{html.escape(name)}**{was} to **{value:g}**?", "param_set",
                 name=name, value=value)

    def _import_clicked(self) -> None:
        text = str(self.p_file.value)
        if not text.strip():
            self._notify("Nothing to import", "Paste a .params file first.")
            return
        lines = sum(1 for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#"))
        # the station parses the whole file before it sets anything: one bad line changes nothing
        self.ask("Import parameters", f"Set the **{lines}** parameters of this file on the vehicle?", "params_import",
                 text=text)

    def _export(self) -> None:
        board = self._board()
        text = board.export_params() if board is not None else ""
        if not text:
            self._notify("Nothing to export", "Read the parameters first.")
            return
        self._download("vehicle.params", text.encode())

    # ------------------------------------------------------------ showing

    def set_in_control(self, in_control: bool) -> None:
        for key, b in self.buttons.items():
            b.disabled = not in_control and key != "params_export"
        for h in self.inputs:
            h.disabled = not in_control

    def refresh(self) -> None:
        """Redraw what changed on the board (cheap when nothing did)."""
        board = self._board()
        if board is None:
            return
        version, family, modes, params = board.snapshot()
        if version == self._version:
            return
        self._version = version
        if modes and tuple(modes) != tuple(self.mode.options):
            self.mode.options = tuple(modes)
            self.mode.label = f"Mode ({'ArduPilot' if family == 'ardupilot' else 'PX4'})"
        if params is not self._params:
            self._params = params
            self._show_params()
        self._show_capture(getattr(board, "capture", None))
        rows = board.results(self.origin)[:3]
        self.feedback.content = "".join(
            f"<div data-aerotag='vehicle-result' data-ok='{int(r.ok)}' style='font-size:12px;color:"
            f"{'#2e7d32' if r.ok else '#c62828'}'>{'✔' if r.ok else '✖'} {html.escape(r.message)}</div>"
            for r in rows)

    def _show_capture(self, status) -> None:
        if status is None:
            return
        dot = "<span style='color:#c62828'>&#9679;</span> " if status.recording else ""
        self.camera_status.content = (f"<div data-aerotag='camera-status' data-recording='{int(status.recording)}' "
                                      f"style='font-size:12px'>{dot}{html.escape(status.describe())}</div>")

    def _show_params(self) -> None:
        q = str(self.search.value).strip().upper()
        hits = [p for n, p in sorted(self._params.items()) if q in n]
        body = "".join(f"<tr data-param='{html.escape(p.name)}'><td>{html.escape(p.name)}</td>"
                       f"<td style='text-align:right'>{int(p.value) if p.is_int else f'{p.value:g}'}</td></tr>"
                       for p in hits[:MAX_PARAM_ROWS])
        more = (f"<div>… {len(hits) - MAX_PARAM_ROWS} more: narrow the search</div>"
                if len(hits) > MAX_PARAM_ROWS else "")
        none = "<div>no parameters read yet</div>" if not self._params else ""
        self.table.content = (f"<div style='font-size:12px'>{none}<table data-aerotag='params'>{body}</table>"
                              f"{more}</div>")
