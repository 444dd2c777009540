"""Non-learning policies (all implement :class:`uavnav.planners.base.Policy`).

- ``greedy``: straight at the target (sensors only; dead-reckons the covered target).
- ``apf``: artificial potential field on the rangefinder + attraction to the target (sensors only).
- ``track``: Kalman tracks of rangefinder detections + velocity-obstacle search (sensors only).
- ``track-shared``: ``track`` also fusing other UAVs' shared echoes (``uses_shared``; sensors only).
- ``vo``: velocity obstacles on ground-truth positions, velocities from consecutive frames.
- ``oracle``: beam search against the simulator's exact future (clairvoyant upper bound).

``make_planner(name, scenario, **kwargs)`` builds one with the scenario's geometry; keyword
arguments go to the planner's constructor (e.g. ``horizon=``, ``beam=`` of the oracle).
"""

from __future__ import annotations

from typing import Any

from uavnav.planners.apf import APFPlanner
from uavnav.planners.base import Policy, heading_index
from uavnav.planners.greedy import GreedyPlanner
from uavnav.planners.oracle import OraclePlanner
from uavnav.planners.track import TrackPlanner, TrackSharedPlanner
from uavnav.planners.vo import VOPlanner
from uavnav.sim.scenarios import Scenario, make_scenario

PLANNER_CLASSES: dict[str, type] = {"greedy": GreedyPlanner, "apf": APFPlanner, "track": TrackPlanner,
                                     "track-shared": TrackSharedPlanner, "vo": VOPlanner, "oracle": OraclePlanner}
"""Each planner's class by name (its ``uses_ground_truth`` says whether it reads the simulator's truth, its
``uses_shared``, where set, whether it takes other UAVs' shared echoes)."""
PLANNERS = tuple(PLANNER_CLASSES)


def make_planner(name: str, scenario: str | Scenario = "mixed", **kwargs: Any) -> Policy:
    """The planner ``name`` (one of PLANNERS) set up for ``scenario`` (a name, .toml path or Scenario)."""
    if name not in PLANNERS:
        raise ValueError(f"policy={name!r} is not allowed; choose one of {', '.join(PLANNERS)}")
    s = scenario if isinstance(scenario, Scenario) else make_scenario(scenario)
    if name == "greedy":
        return GreedyPlanner(diagonal=s.diagonal, uav_speed=s.uav_speed, **kwargs)
    if name == "apf":
        return APFPlanner(diagonal=s.diagonal, uav_speed=s.uav_speed, sensor_range=s.sensor_range,
                          uav_radius=s.uav_radius, **kwargs)
    if name in ("track", "track-shared"):
        p = PLANNER_CLASSES[name](diagonal=s.diagonal, uav_speed=s.uav_speed, uav_radius=s.uav_radius,
                         obstacle_radius=s.obstacle_radius, size=s.size, sensor_range=s.sensor_range,
                         drift_std=s.drift_std, **kwargs)
        p.tracker(s.num_sectors)            # its graphs loaded now, as an agent's are when it is built
        return p
    if name == "vo":
        return VOPlanner(diagonal=s.diagonal, uav_speed=s.uav_speed, uav_radius=s.uav_radius, size=s.size,
                         **kwargs)
    return OraclePlanner(**kwargs)


__all__ = ["PLANNERS", "PLANNER_CLASSES", "make_planner", "Policy", "heading_index", "GreedyPlanner", "APFPlanner",
           "VOPlanner", "TrackPlanner", "TrackSharedPlanner", "OraclePlanner"]
