"""MAVLink 2 signing on the vehicle's side (drivers/signing.py): with a key, every frame sent is signed and
every unsigned, badly signed or replayed frame received is refused; SETUP_SIGNING sets, changes or clears
the key over the link."""
from __future__ import annotations

import logging

from drivers.signing import sign_pymavlink
from drivers.sim.vehicle.px4 import AUTOPILOT_COMP, SYSTEM_ID

log = logging.getLogger("drivers.sim.vehicle")


class SigningComponent:
    """State: `signing` (a key is set), `secure_link`, the counts `signing_setups` and
    `signing_setups_refused`.

    `secure_link` says this link is a secure one (the USB cable or bench link a vehicle is first set up
    over): there an unsigned SETUP_SIGNING sets the first key. On any other link only a SETUP_SIGNING
    signed with the current key is obeyed (a key change), so nobody on the radio can set, change or
    clear a key they do not hold."""

    @property
    def rejected_frames(self) -> int:
        """Frames refused for want of a valid signature (0 without signing)."""
        return self._parser.signing.reject_count if self.signing else 0

    def _set_signing_key(self, key: str | bytes, initial_timestamp: int = 0) -> None:
        sign_pymavlink(self._parser, key, sign_outgoing=False, allow_unsigned=lambda mav, msg_id: False)
        for comp in (self._ap, self._gimbal, self._camera):
            sign_pymavlink(comp.mav, key)
            comp.mav.signing.timestamp = max(comp.mav.signing.timestamp, int(initial_timestamp))
        self.signing = True

    def _clear_signing_key(self) -> None:
        for mav in (self._parser, self._ap.mav, self._gimbal.mav, self._camera.mav):
            mav.signing.secret_key = None
            mav.signing.sign_outgoing = False
            mav.signing.allow_unsigned_callback = None
        self.signing = False

    def _on_setup_signing(self, m) -> None:
        """SETUP_SIGNING: a new key (or, all zero with a zero timestamp, signing off), as MAVLink 2 says.
        It must name this vehicle (never a broadcast), and come signed with the current key or, while
        the vehicle has none, over the secure link. MAVLink defines no reply; the station sees the
        vehicle's next heartbeats signed with the new key."""
        key = bytes(m.secret_key)
        targeted = m.target_system == SYSTEM_ID and m.target_component in (AUTOPILOT_COMP, 0)
        # with a key set, the parser only lets validly signed frames through: this one was signed with it
        authorised = self.signing or self.secure_link
        if not targeted or not authorised or len(key) != 32:
            self.signing_setups_refused += 1
            log.warning("sim: SETUP_SIGNING refused (%s)", "not addressed to this vehicle" if not targeted else
                        "unsigned, on a link that is not secure" if not authorised else "bad key length")
            return
        if not any(key) and m.initial_timestamp == 0:
            self._clear_signing_key()
        else:
            self._set_signing_key(key, m.initial_timestamp)
        self.signing_setups += 1
        self._next.clear()  # say so at once: the next heartbeat goes out under the new key

    SIGNING_MESSAGES = {"SETUP_SIGNING": _on_setup_signing}
