"""Who may see and do what: pilot (controls) and supervisor (read-only), exposure and tokens.

The rules:
- Both views bind to 127.0.0.1 unless configured otherwise.
- A view bound to any other address refuses to start without a token, and then every browser that
  connects sees only a token prompt until it enters the right one.
- viser's share tunnel is never used: the share button is hidden and the server-side request refused.
- Everyone connected, to either view, is listed on both pages (`Presence`).
"""
from __future__ import annotations

import hmac
import ipaddress
import threading
import time
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Literal

Role = Literal["pilot", "supervisor"]
ROLES: tuple[str, ...] = ("pilot", "supervisor")


class ExposureError(ValueError):
    """The view was asked to listen where it may not (no token, bad address)."""


def is_loopback(host: str) -> bool:
    if host in ("localhost", "ip6-localhost"):
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False  # a host name that is not localhost: treat as exposed


def check_exposure(host: str, token: str) -> bool:
    """True when clients must present the token; raises ExposureError when exposed without one."""
    if not host:
        raise ExposureError("web.host is empty: give an address (127.0.0.1 keeps the view local)")
    if is_loopback(host):
        return bool(token)
    if not token or len(token) < 8:
        raise ExposureError(
            f"the web view would listen on {host}, beyond this machine: set a token of at least 8 "
            "characters (--set web.token=...) or keep web.host=127.0.0.1")
    return True


@dataclass(frozen=True, slots=True)
class Secrets:
    """Each role's own secret (a supervisor's never opens the pilot's page) and the TLS files, if any."""

    pilot: str
    supervisor: str
    tls_cert: str = ""
    tls_key: str = ""

    @property
    def tls(self) -> bool:
        return bool(self.tls_cert)


def role_secrets(web: Mapping[str, Any]) -> Secrets:
    """The `[web]` table's secrets, checked: raises ExposureError with what to set.

    Beyond 127.0.0.1 both roles need a secret of their own (at least 8 characters, not the same) and
    the view must speak HTTPS (`tls_cert` + `tls_key`), or the secrets would cross the network in
    clear; behind a TLS reverse proxy the view stays on 127.0.0.1. On 127.0.0.1 a supervisor secret
    is optional, but never the pilot's."""
    host = str(web.get("host", "127.0.0.1"))
    s = Secrets(str(web.get("token", "")), str(web.get("supervisor_token", "")),
                str(web.get("tls_cert", "")), str(web.get("tls_key", "")))
    check_exposure(host, s.pilot)
    if bool(s.tls_cert) != bool(s.tls_key):
        raise ExposureError("HTTPS needs both web.tls_cert and web.tls_key (PEM files)")
    if s.supervisor and s.supervisor == s.pilot:
        raise ExposureError("web.supervisor_token is the pilot's web.token: give the supervisor a secret "
                            "of their own, or a supervisor could open the pilot page")
    if not is_loopback(host):
        if len(s.supervisor) < 8:
            raise ExposureError(
                f"the web view would listen on {host}: set the supervisor's own secret "
                "(--set web.supervisor_token=..., at least 8 characters, not the pilot's web.token)")
        if not s.tls:
            raise ExposureError(
                f"the web view would listen on {host} over plain HTTP, so the secrets would cross the "
                "network in clear: set web.tls_cert and web.tls_key, or keep web.host=127.0.0.1 behind "
                "a TLS reverse proxy (docs/webview.md)")
    return s


def exposure_problem(web: Mapping[str, Any]) -> str | None:
    """What is wrong with a `[web]` settings table's exposure (host without secrets or HTTPS), or None:
    for commands that refuse an unsafe exposure before they start anything."""
    try:
        role_secrets(web)
    except ExposureError as e:
        return str(e)
    return None


def token_matches(given: str, expected: str) -> bool:
    return hmac.compare_digest(given.encode(), expected.encode())


@dataclass(frozen=True, slots=True)
class Visitor:
    role: Role
    client_id: int
    address: str
    since_s: float  # wall clock
    authorised: bool


class Presence:
    """Everyone connected to any view; shared by the pilot's and the supervisor's servers (thread-safe)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._visitors: dict[tuple[str, int], Visitor] = {}
        self.version = 0  # bumps on every change, so pages redraw only when needed

    def join(self, role: Role, client_id: int, address: str, *, authorised: bool) -> Visitor:
        v = Visitor(role, client_id, address, time.time(), authorised)
        with self._lock:
            self._visitors[(role, client_id)] = v
            self.version += 1
        return v

    def authorise(self, role: Role, client_id: int) -> None:
        with self._lock:
            v = self._visitors.get((role, client_id))
            if v is not None:
                self._visitors[(role, client_id)] = Visitor(v.role, v.client_id, v.address, v.since_s, True)
                self.version += 1

    def leave(self, role: Role, client_id: int) -> None:
        with self._lock:
            if self._visitors.pop((role, client_id), None) is not None:
                self.version += 1

    def visitors(self) -> list[Visitor]:
        with self._lock:
            return sorted(self._visitors.values(), key=lambda v: (ROLES.index(v.role), v.since_s))


# ------------------------------------------------------------------ single point of control

# What a pilot page can send (ui.controls and the alert buttons). Every one of them needs control,
# except the two that only ever bring the drone down or home: any authorised pilot page may send
# those (after a confirmation when it does not hold control), and the holder is told.
PILOT_INTENTS: frozenset[str] = frozenset({
    "arm", "disarm", "takeoff", "land", "rtl", "hold", "mission_start", "mission_pause",
    "gimbal", "point_at", "follow", "ack_alert", "mission_upload",
    # ui/vehicle_panel.py and the map's click-to-act (docs/webview.md, "Intents")
    "goto", "roi", "add_waypoint", "set_altitude", "set_speed", "set_mode", "photo", "video_start", "video_stop",
    "params_refresh", "param_set", "params_import", "fence_upload", "fence_download", "manual_control",
    "manual_stop"})
EMERGENCY_INTENTS: frozenset[str] = frozenset({"land", "rtl"})


@dataclass(frozen=True, slots=True)
class Holder:
    client_id: int
    address: str
    since_s: float  # wall clock

    @property
    def label(self) -> str:
        return f"pilot@{self.address}"


@dataclass(frozen=True, slots=True)
class Decision:
    allowed: bool
    reason: str  # what the page and the log are told
    override: bool = False  # an emergency intent from a page without control


class ControlLease:
    """Which pilot page commands the drone: at most one at a time (thread-safe).

    The first authorised pilot page to connect while control is free holds it (`claim_if_free`).
    Another pilot page takes it only on purpose (`take`: its user pressed *Take control* and
    confirmed). When the holder disconnects control becomes free and is *not* passed on to a page
    that is already open: nobody there asked to fly, and whoever sits at it may not be watching; the
    next pilot page to connect, or an open one whose user presses *Take control*, gets it.
    `decide` is what the web view asks before it publishes any intent from a pilot page.
    """

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._holder: Holder | None = None
        self.version = 0  # bumps on every change, so pages redraw only when needed

    @property
    def holder(self) -> Holder | None:
        with self._lock:
            return self._holder

    def holds(self, client_id: int) -> bool:
        with self._lock:
            return self._holder is not None and self._holder.client_id == client_id

    def claim_if_free(self, client_id: int, address: str) -> bool:
        """Give control to this page if nobody holds it; True when it now holds control."""
        with self._lock:
            if self._holder is None:
                self._holder = Holder(client_id, address, time.time())
                self.version += 1
            return self._holder.client_id == client_id

    def take(self, client_id: int, address: str) -> Holder | None:
        """Move control to this page; returns the previous holder (None when it was free or already this page)."""
        with self._lock:
            prev = self._holder
            if prev is not None and prev.client_id == client_id:
                return None
            self._holder = Holder(client_id, address, time.time())
            self.version += 1
            return prev

    def release(self, client_id: int) -> bool:
        """The page left: if it held control, control is free now (True)."""
        with self._lock:
            if self._holder is None or self._holder.client_id != client_id:
                return False
            self._holder = None
            self.version += 1
            return True

    def decide(self, client_id: int, intent_name: str) -> Decision:
        with self._lock:
            holder = self._holder
        if intent_name not in PILOT_INTENTS:
            return Decision(False, f"'{intent_name}' is not a pilot command")
        if holder is not None and holder.client_id == client_id:
            return Decision(True, "in control")
        held = f"{holder.label} is in control" if holder is not None else "nobody is in control"
        if intent_name in EMERGENCY_INTENTS:
            return Decision(True, f"emergency command without control ({held})", override=True)
        return Decision(False, f"this page is not in control ({held}): press Take control first")
