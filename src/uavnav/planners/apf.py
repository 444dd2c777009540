"""`apf`: an artificial potential field on the rangefinder, from the sensors only.

Forces (metres; ``u_k`` is the unit vector of heading k, ``d_k`` the rangefinder distance of
sector k, ``c_k = max(d_k - uav_radius, c_min)`` the clearance it leaves the UAV's disc):

    F_att = k_att * unit(target offset)
    F_rep = - sum over sectors with d_k < d0 of  k_rep * (1/c_k - 1/(d0 - uav_radius)) / c_k**2 * u_k
    F     = F_att + F_rep

The UAV flies the heading nearest the direction of F (the attraction alone when F vanishes).
With ``num_sectors`` S other than 16, u_k is sector k's centre direction and k_rep is scaled by
16 / S, so the sum stays the same integral over the sensor ring (a wall pushes as hard at 32 sectors).
Default gains (tuned on `mixed` training seeds, not on evaluation seeds): ``k_att = 1``,
``k_rep = 300`` m^2, influence distance ``d0 = 25`` m (from the UAV centre), ``c_min = 0.5`` m.
Walls are in the rangefinder readings too, so the field also pushes the UAV off the boundary;
the gains keep that push below the attraction at the target's smallest wall distance (20 m).
The target offset comes from the sensors while visible and is dead-reckoned with the UAV's own
flown steps once it is covered (exactly like ``greedy``); the policy state is that offset.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from uavnav.planners.base import heading_index
from uavnav.planners.greedy import GreedyPlanner
from uavnav.sim.sensors import NUM_SECTORS, readings, sector_units
from uavnav.sim.world import UNIT_HEADINGS


class APFPlanner(GreedyPlanner):
    """Attraction to the (remembered) target plus repulsion from every close rangefinder echo."""

    name = "apf"
    uses_ground_truth = False

    def __init__(self, diagonal: float = 500.0 * np.sqrt(2.0), uav_speed: float = 5.0,
                 sensor_range: float = 100.0, uav_radius: float = 3.0, k_att: float = 1.0,
                 k_rep: float = 300.0, d0: float = 25.0, c_min: float = 0.5) -> None:
        super().__init__(diagonal=diagonal, uav_speed=uav_speed)
        for key, v in (("sensor_range", sensor_range), ("k_att", k_att), ("d0", d0), ("c_min", c_min)):
            if not np.isfinite(v) or v <= 0:
                raise ValueError(f"apf: {key} must be a positive number, got {v!r}")
        if not np.isfinite(k_rep) or k_rep < 0:
            raise ValueError(f"apf: k_rep must be a non-negative number, got {k_rep!r}")
        if d0 <= uav_radius + c_min:
            raise ValueError(f"apf: d0 must exceed uav_radius + c_min = {uav_radius + c_min}, got {d0!r}")
        self.sensor_range = float(sensor_range)
        self.uav_radius = float(uav_radius)
        self.k_att, self.k_rep, self.d0, self.c_min = float(k_att), float(k_rep), float(d0), float(c_min)

    def force(self, obs: np.ndarray, off_n2: np.ndarray) -> np.ndarray:
        """The resulting force (N, 2) for observations and target offsets."""
        d = readings(obs).astype(np.float64) * self.sensor_range
        ns = d.shape[1]                                   # num_sectors (16 = the paper)
        k_rep = self.k_rep * (NUM_SECTORS / ns)           # the gains are per 22.5 degrees of sensor ring
        c = np.maximum(d - self.uav_radius, self.c_min)
        c0 = self.d0 - self.uav_radius
        mag = np.where(d < self.d0, k_rep * (1.0 / c - 1.0 / c0) / (c * c), 0.0)           # (N, S)
        rep = -mag @ (UNIT_HEADINGS if ns == NUM_SECTORS else sector_units(ns))
        norm = np.hypot(off_n2[:, 0], off_n2[:, 1])
        att = self.k_att * off_n2 / np.where(norm > 0, norm, 1.0)[:, None]
        return att + rep

    def act(self, obs: np.ndarray, state: np.ndarray, explore: bool = False,
            world: Any = None) -> tuple[np.ndarray, np.ndarray]:
        """Policy protocol: (int64 headings (N,), next state) for a batch of observations (N, num_sectors + 2)."""
        off = self.target_offset(obs, state)
        f = self.force(obs, off)
        a = heading_index(np.arctan2(f[:, 1], f[:, 0]))
        return a, off - self.uav_speed * UNIT_HEADINGS[a]
