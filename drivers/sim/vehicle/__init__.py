"""The simulated PX4-flavour vehicle (see sim_vehicle.py)."""
from drivers.sim.vehicle.sim_vehicle import *  # noqa: F401,F403
from drivers.sim.vehicle.sim_vehicle import DEFAULT_HOME, MAIN_AUTO, SUB_LOITER, SimVehicle, command_id  # noqa: F401
