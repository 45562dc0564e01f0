"""Parameter files as QGroundControl and Mission Planner write them.

QGroundControl (`Vehicle-Id Component-Id Name Value Type`, tab separated, `#` comments):
    1	1	MPC_XY_CRUISE	8.000000000000000000	9
Mission Planner (`NAME,VALUE`, `#` comments; some versions separate with a space or a tab):
    MPC_XY_CRUISE,8
A file is read whole before anything is used, so one line that does not parse fails the import
with its line number and nothing is changed.
"""
from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

# MAV_PARAM_TYPE: what QGroundControl writes in its last column
PARAM_TYPE_INT32, PARAM_TYPE_REAL32 = 6, 9
_INT_TYPES = frozenset({1, 2, 3, 4, 5, 6, 7, 8})


class ParamsFileError(ValueError):
    """A parameter file that cannot be used; the message names the line and what is wrong."""


@dataclass(frozen=True, slots=True)
class ParamValue:
    name: str
    value: float
    is_int: bool = False


def _name_ok(name: str) -> bool:
    return 0 < len(name) <= 16 and all(c.isalnum() or c == "_" for c in name)


def parse_params(text: str) -> list[ParamValue]:
    """Every parameter of a QGroundControl or Mission Planner file; ParamsFileError on the first bad line."""
    out: list[ParamValue] = []
    seen: dict[str, int] = {}
    for lineno, raw in enumerate(text.splitlines(), 1):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        cols = line.split("\t") if "\t" in line else line.split(",") if "," in line else line.split()
        cols = [c.strip() for c in cols]
        if len(cols) == 5:  # QGroundControl
            _, _, name, value, ptype = cols
            try:
                is_int = int(ptype) in _INT_TYPES
            except ValueError:
                raise ParamsFileError(f"line {lineno}: type '{ptype}' is not a MAV_PARAM_TYPE number: "
                                      f"{raw!r}") from None
        elif len(cols) == 2:  # Mission Planner
            name, value = cols
            is_int = None
        else:
            raise ParamsFileError(f"line {lineno}: expected 'NAME,VALUE' (Mission Planner) or 5 tab-separated "
                                  f"columns (QGroundControl), got {len(cols)} field(s): {raw!r}")
        if not _name_ok(name):
            raise ParamsFileError(f"line {lineno}: '{name}' is not a parameter name (letters, digits, _; "
                                  f"at most 16): {raw!r}")
        try:
            v = float(value)
        except ValueError:
            raise ParamsFileError(f"line {lineno}: value '{value}' of {name} is not a number: {raw!r}") from None
        if not math.isfinite(v):
            raise ParamsFileError(f"line {lineno}: value of {name} is not finite: {raw!r}")
        if is_int is None:
            is_int = v == int(v) and "." not in value and "e" not in value.lower()
        if name in seen:
            raise ParamsFileError(f"line {lineno}: {name} is set twice (first on line {seen[name]})")
        seen[name] = lineno
        out.append(ParamValue(name, v, bool(is_int)))
    if not out:
        raise ParamsFileError("the file holds no parameters")
    return out


def check_against(params: list[ParamValue], on_board: Mapping[str, ParamValue]) -> None:
    """ParamsFileError when the file names parameters the vehicle does not have (a file for another
    vehicle or firmware): such an import would change some parameters and silently skip others."""
    unknown = [p.name for p in params if p.name not in on_board]
    if unknown:
        more = f" and {len(unknown) - 8} more" if len(unknown) > 8 else ""
        raise ParamsFileError(f"the vehicle has no parameter {', '.join(unknown[:8])}{more}: nothing was changed")


def format_qgc(params: Mapping[str, ParamValue], *, system_id: int = 1, component_id: int = 1,
               vehicle: str = "AeroTag") -> str:
    """A QGroundControl parameter file (Mission Planner reads it too)."""
    lines = [f"# Onboard parameters for {vehicle}", "#", "# Vehicle-Id Component-Id Name Value Type"]
    for name in sorted(params):
        p = params[name]
        value = str(int(p.value)) if p.is_int else f"{p.value:.18f}"
        ptype = PARAM_TYPE_INT32 if p.is_int else PARAM_TYPE_REAL32
        lines.append(f"{system_id}\t{component_id}\t{name}\t{value}\t{ptype}")
    return "\n".join(lines) + "\n"


def format_mission_planner(params: Mapping[str, ParamValue]) -> str:
    return "".join(f"{n},{int(p.value) if p.is_int else repr(float(p.value))}\n" for n, p in sorted(params.items()))
