"""The simulated PX4-flavour vehicle, one module per component (sim_vehicle.py says which)."""
from drivers.sim.vehicle.faults import COMMAND_NAMES, Faults, command_id
from drivers.sim.vehicle.flight import SimPose, Wind
from drivers.sim.vehicle.frames import DEFAULT_HOME
from drivers.sim.vehicle.params import DEFAULT_PARAMS
from drivers.sim.vehicle.px4 import MAIN_AUTO, MODE_NAMES, SUB_LOITER
from drivers.sim.vehicle.sim_vehicle import SimVehicle
from fusion.geodesy import enu_to_geo, geo_to_enu

__all__ = ["COMMAND_NAMES", "DEFAULT_HOME", "DEFAULT_PARAMS", "Faults", "MAIN_AUTO", "MODE_NAMES",
           "SUB_LOITER", "SimPose", "SimVehicle", "Wind", "command_id", "enu_to_geo", "geo_to_enu"]
