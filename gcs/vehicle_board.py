"""What the pilot's Vehicle tab (ui/vehicle_panel.py) shows that is not telemetry: the vehicle
family's flight modes, its parameters as last read, and the outcome of each command sent from a page.
The drone-link stage writes it (gcs/stages/pilot_commands.py), the pages read it (duck-typed: ui
imports nothing of gcs); thread-safe, since viser's threads read.
"""
from __future__ import annotations

import threading
import time
from collections import deque
from dataclasses import dataclass

from drivers.params_file import ParamValue, format_qgc
from drivers.vehicle import CaptureStatus


@dataclass(frozen=True, slots=True)
class CommandResult:
    wall_s: float
    intent: str
    origin: str
    ok: bool
    message: str


class VehicleBoard:
    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.family = "px4"
        self.mode_names: list[str] = []
        self.params: dict[str, ParamValue] = {}
        self.params_read_s: float | None = None
        self._results: deque[CommandResult] = deque(maxlen=50)
        self.capture: CaptureStatus | None = None  # the camera's last capture status
        self.version = 0  # bumps on every change, so pages redraw only when needed

    def set_modes(self, family: str, names: list[str]) -> None:
        with self._lock:
            if (family, names) != (self.family, self.mode_names):
                self.family, self.mode_names = family, list(names)
                self.version += 1

    def set_params(self, params: dict[str, ParamValue]) -> None:
        with self._lock:
            self.params = dict(params)
            self.params_read_s = time.time()
            self.version += 1

    def update_param(self, p: ParamValue) -> None:
        with self._lock:
            self.params[p.name] = p
            self.version += 1

    def result(self, intent: str, origin: str, ok: bool, message: str) -> None:
        with self._lock:
            self._results.append(CommandResult(time.time(), intent, origin, ok, message))
            self.version += 1

    def set_capture(self, status: CaptureStatus) -> None:
        with self._lock:
            if status != self.capture:
                self.capture = status
                self.version += 1

    def results(self, origin: str | None = None) -> list[CommandResult]:
        """Newest first; only those from `origin` when given, and those for every page (origin "*")."""
        with self._lock:
            return [r for r in reversed(self._results) if origin is None or r.origin in (origin, "*")]

    def snapshot(self) -> tuple[int, str, list[str], dict[str, ParamValue]]:
        with self._lock:
            return self.version, self.family, list(self.mode_names), dict(self.params)

    def export_params(self) -> str:
        """The parameters as last read, as a QGroundControl `.params` file ("" when none were read)."""
        with self._lock:
            return format_qgc(self.params) if self.params else ""
