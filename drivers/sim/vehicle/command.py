"""A received COMMAND_LONG / COMMAND_INT, as the command handlers see it."""
from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class Command:
    """`p` holds params 1..7 (for COMMAND_INT, x and y stay the integer degE7 the wire carries)."""

    id: int
    p: tuple[float, float, float, float, float, float, float]
    is_int: bool
    frame: int  # COMMAND_INT's frame; 0 for COMMAND_LONG
    src: tuple[int, int]  # sender's (system, component)

    @classmethod
    def from_message(cls, m) -> "Command":
        is_int = m.get_type() == "COMMAND_INT"
        p = (m.param1, m.param2, m.param3, m.param4, m.x if is_int else m.param5,
             m.y if is_int else m.param6, m.z if is_int else m.param7)
        return cls(m.command, p, is_int, m.frame if is_int else 0, (m.get_srcSystem(), m.get_srcComponent()))

    def lat_lon_deg(self) -> tuple[float, float]:
        return (self.p[4] / 1e7, self.p[5] / 1e7) if self.is_int else (self.p[4], self.p[5])
