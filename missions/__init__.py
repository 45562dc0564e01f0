"""Mission data that ships with AeroTag: the simulator's scenarios (scenarios/*.toml), example
QGroundControl plans (*.plan) and the demo fields' orthophotos (maps/). A package, not a loose folder, so that an installed wheel carries them
and `gcs demo` runs outside the checkout; it holds data only and imports nothing."""
from pathlib import Path

HERE = Path(__file__).resolve().parent
SCENARIO_DIR = HERE / "scenarios"
MAP_DIR = HERE / "maps"
