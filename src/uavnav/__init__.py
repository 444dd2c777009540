"""uavnav: UAV navigation among fast drifting obstacles (a reproduction of Layered-RQN)."""

from uavnav import envs as _envs  # noqa: F401  (registers uavnav/Airspace-v0)
from uavnav.envs import ENV_ID
from uavnav.sim.scenarios import Scenario, make_scenario

__version__ = "0.1.0"
__all__ = ["ENV_ID", "Scenario", "make_scenario", "__version__"]
