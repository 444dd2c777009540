"""Optional network inputs of the baselines (DQN family, DRQN): the inputs our Layered-RQN gets, so that a
comparison with it can give both the same information (docs/findings.md, "What do the baselines gain from
Layered-RQN's front end?").

``sensor_delta``   the readings' change since the last frame (S numbers; 0 at an episode's first frame).
``tracker_input``  the ``track`` front end's clearance of each of the 16 headings (16 numbers: its worst
                   predicted miss distance in metres, clipped at +-``tracker_clip`` and divided by it). The front
                   end sees only the observation (``uses_ground_truth = False``); its tracks are part of the
                   acting state, reset per env at an episode start like every other row of it.

``tracker_veto``   (with ``tracker_input``) acting only: the greedy heading is the best-valued one among those whose
                   clearance is > 0; with none clear, the one with the largest clearance (Layered-RQN's veto: the
                   front end can refuse a heading, the learnt values choose among the rest). Learning is
                   unchanged (the TD target's max is over all 16 headings).

Both inputs are appended after the frame's own input, in this order. The hooks are called by the agents'
``blank_state`` / ``preprocess`` / ``policy_step``; ``preprocess`` takes in the frame on a copy of the
carried tracks, so that computing the next input for replay changes nothing the next step sees.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from uavnav.agents.features import encode_bearing
from uavnav.sim.world import NUM_HEADINGS


class ExtraInputs:
    """Mixin of an :class:`uavnav.agents.base.Agent` whose config has ``sensor_delta``, ``tracker_input``,
    ``tracker_tracks`` and ``tracker_clip``."""

    config: Any
    spec: Any
    make_tracker: Any
    _front: Any = None
    _front_after: Any = None

    def extra_width(self) -> int:
        """Numbers these options add to one frame's input."""
        c = self.config
        return (self.spec.num_sectors if c.sensor_delta else 0) + (NUM_HEADINGS if c.tracker_input else 0)

    def front_end(self):
        """The batched ``track`` front end (built once, for this agent's geometry: ``Agent.make_tracker``)."""
        if self._front is None:
            self._front = self.make_tracker()           # Agent.make_tracker: the geometry Layered-RQN's uses
        return self._front

    def extra_blank(self, n: int) -> dict[str, np.ndarray]:
        """The options' part of the acting state of n envs at an episode start."""
        c, st = self.config, {}
        if c.sensor_delta:
            st["prev_range"] = np.full((n, self.spec.num_sectors), np.nan, dtype=np.float32)   # NaN: none yet
        if c.tracker_input:
            st.update(self.front_end().initial_state(n))
        return st

    def preprocess(self, obs: np.ndarray, state: dict) -> tuple[np.ndarray, np.ndarray]:
        """The shared network input (``Agent.preprocess``: target memory applied) with the bearing encoded
        (``bearing_encoding``), then the optional inputs (:meth:`extra_features`)."""
        x, offset = super().preprocess(obs, state)   # type: ignore[misc]  (the Agent after this mixin)
        x = encode_bearing(x, self.config.bearing_encoding)
        extra = self.extra_features(obs, state)
        return (np.concatenate([x, *extra], axis=1) if extra else x), offset

    def extra_features(self, obs: np.ndarray, state: dict) -> list[np.ndarray]:
        """The options' inputs for raw observations ``obs`` (N, obs_dim) given the carried ``state``."""
        c, ns, parts = self.config, self.spec.num_sectors, []
        if c.sensor_delta:
            now, prev = np.asarray(obs, dtype=np.float32)[:, :ns], state["prev_range"]
            parts.append(np.where(np.isnan(prev), 0.0, now - prev).astype(np.float32))
        if c.tracker_input:
            clear, self._front_after = self.front_pass(self.front_end(), obs, state)   # the carried state unchanged
            parts.append((np.clip(clear, -c.tracker_clip, c.tracker_clip) / c.tracker_clip).astype(np.float32))
        return parts

    def greedy_heading(self, q_nk: np.ndarray, x_nd: np.ndarray) -> np.ndarray:
        """argmax of the Q-values (N, 16), or with ``tracker_veto`` among the headings the front end finds clear
        (its clearances: the last 16 numbers of the frame input ``x_nd``)."""
        if not self.config.tracker_veto:
            return q_nk.argmax(axis=1)
        clear = x_nd[:, -NUM_HEADINGS:]
        ok = clear > 0.0
        by_q = np.where(ok, q_nk, -np.inf).argmax(axis=1)
        return np.where(ok.any(axis=1), by_q, clear.argmax(axis=1))   # none clear: the least blocked

    def extra_next(self, obs: np.ndarray, actions: np.ndarray) -> dict[str, np.ndarray]:
        """The options' next acting state after flying ``actions`` (call right after :meth:`extra_features`
        on the same ``obs``)."""
        c, st = self.config, {}
        if c.sensor_delta:
            st["prev_range"] = np.ascontiguousarray(np.asarray(obs, dtype=np.float32)[:, :self.spec.num_sectors])
        if c.tracker_input:
            st.update(self.front_end().predict(self._front_after, actions))
        return st
