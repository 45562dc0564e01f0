"""The pilot's controls: flight actions, gimbal, point-at and follow the selected person.

Controls never touch the vehicle: each click becomes an `Intent` handed to `emit` (the web stage
publishes it on the bus "intent", where the drone link executes it). Actions that can hurt someone
when clicked by mistake (arm, disarm, take off, start the mission) open a confirmation dialog first;
the ones a pilot reaches for in an emergency (land, return to launch, hold) act on one click.
Only the page in control (ui.roles.ControlLease) commands: on the others every control is disabled
except Land and Return to launch, which any pilot page may send after a confirmation (the holder is
told). Disabling is only what the page shows: the web view refuses a forged click server-side.
"Keep following" sends one `follow` intent with the person's stable key (their watch when tagged);
the drone link re-aims the gimbal at that person's ground position until told otherwise.
"""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from fusion.types import Intent
from ui.roles import EMERGENCY_INTENTS

Emit = Callable[[Intent], None]


@dataclass(frozen=True, slots=True)
class Action:
    intent: str
    label: str
    confirm: str | None  # the question asked before acting, None = act at once
    color: str | None = None


FLIGHT_ACTIONS: tuple[Action, ...] = (
    Action("arm", "Arm", "Arm the motors? Propellers may start spinning."),
    Action("takeoff", "Take off", "Take off now to the configured takeoff altitude?", "green"),
    Action("land", "Land", None, "orange"),
    Action("rtl", "Return to launch", None, "orange"),
    Action("hold", "Hold", None, "blue"),
    Action("disarm", "Disarm", "Disarm the motors? In the air this makes the drone fall.", "red"),
)
MISSION_ACTIONS: tuple[Action, ...] = (
    Action("mission_start", "Start mission", "Start (or resume) the uploaded mission?", "green"),
    Action("mission_pause", "Pause mission", None, "yellow"),
)


class Controls:
    """The control tab of one pilot's page.

    `selected()` says which person the page has selected (a PersonRow key) and `target_of(key)`
    gives that person's ground target as Intent args (or None when not on the ground map).
    """

    def __init__(self, gui, *, emit: Emit, origin: str, selected: Callable[[], str | None],
                 target_of: Callable[[str], dict | None], notify: Callable[[str, str], None],
                 stable_key: Callable[[str], str] = lambda k: k) -> None:
        self.gui = gui
        self._stable_key = stable_key
        self._emit = emit
        self.origin = origin
        self._selected = selected
        self._target_of = target_of
        self._notify = notify
        self.following: str | None = None
        self.in_control = True
        self._quiet = False  # set while showing another page's follow, so nothing is sent
        self._modal = None
        self.buttons: dict[str, object] = {}
        with gui.add_folder("Flight"):
            for a in FLIGHT_ACTIONS:
                self._add_action(a)
        with gui.add_folder("Mission"):
            for a in MISSION_ACTIONS:
                self._add_action(a)
        with gui.add_folder("Gimbal"):
            self.pitch = gui.add_slider("Pitch (°)", min=-90.0, max=30.0, step=1.0, initial_value=-45.0)
            self.yaw = gui.add_slider("Yaw (°)", min=-180.0, max=180.0, step=1.0, initial_value=0.0,
                                      hint="relative to the drone's heading")
            set_btn = gui.add_button("Set gimbal")
            set_btn.on_click(lambda _e: self.send("gimbal", pitch_deg=float(self.pitch.value),
                                                  yaw_deg=float(self.yaw.value)))
            self.buttons["gimbal"] = set_btn
            point = gui.add_button("Point camera at selected person")
            point.on_click(lambda _e: self.point_at_selected())
            self.buttons["point_at"] = point
            self.follow = gui.add_checkbox("Keep following selected person", initial_value=False)
            self.follow.on_update(lambda _e: self._follow_changed())

    def _add_action(self, a: Action) -> None:
        b = self.gui.add_button(a.label, color=a.color)
        b.on_click(lambda _e, a=a: self._clicked(a))
        self.buttons[a.intent] = b

    def _clicked(self, a: Action) -> None:
        if not self.in_control and a.intent in EMERGENCY_INTENTS:
            self.ask(Action(a.intent, a.label, f"This page is **not in control**. {a.label} anyway? "
                                               "The pilot in control will be told.", a.color))
        elif a.confirm:
            self.ask(a)
        else:
            self.send(a.intent)

    def set_in_control(self, in_control: bool) -> None:
        """Enable every control (this page holds control) or only the emergency ones."""
        self.in_control = in_control
        for name, b in self.buttons.items():
            b.disabled = not in_control and name not in EMERGENCY_INTENTS
        for h in (self.pitch, self.yaw, self.follow):
            h.disabled = not in_control

    def send(self, name: str, **args) -> Intent:
        intent = Intent(name, dict(args), origin=self.origin)
        self._emit(intent)
        return intent

    def ask(self, a: Action) -> None:
        if self._modal is not None:
            self._modal.close()
        modal = self.gui.add_modal(f"Confirm: {a.label}")
        self._modal = modal
        with modal:
            self.gui.add_markdown(a.confirm or "")
            yes = self.gui.add_button(f"Yes, {a.label.lower()}", color="red")
            no = self.gui.add_button("Cancel")

            @yes.on_click
            def _(_e) -> None:
                self._close_modal(modal)
                self.send(a.intent)

            @no.on_click
            def _(_e) -> None:
                self._close_modal(modal)

    def _close_modal(self, modal) -> None:
        if not modal.closed:
            modal.close()
        if self._modal is modal:
            self._modal = None

    def point_at_selected(self) -> Intent | None:
        key = self._selected()
        target = self._target_of(key) if key else None
        if target is None:
            self._notify("Nothing to point at", "Select a person who is on the ground map first.")
            return None
        return self.send("point_at", **target)

    def show_following(self, key: str | None) -> None:
        """Show what the drone follows now (as another page commanded it) without sending anything."""
        self._quiet = True
        try:
            self.following = key
            self.follow.value = key is not None
        finally:
            self._quiet = False

    def _follow_changed(self) -> None:
        if self._quiet:
            return
        if self.follow.value:
            key = self._selected()
            if not key or self._target_of(key) is None:
                self._notify("Nothing to follow", "Select a person who is on the ground map first.")
                self.follow.value = False
                return
            self.following = self._stable_key(key)  # the wearer, so a tracker ID switch does not lose them
            self.send("follow", track_id=key, key=self.following)
        else:
            if self.following is not None:
                self.send("follow", track_id=None)
            self.following = None
