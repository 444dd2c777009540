"""The planner ``track-shared``: ``track`` fusing other UAVs' shared echoes. Without echoes it flies as ``track``; an
obstacle echoed far beyond its own range blocks the headings it will cross, where ``track`` sees nothing; real echoes
of the swarm give tracks of obstacles beyond the own range that follow the truth."""

from __future__ import annotations

import math

import numpy as np
import pytest

from uavnav.eval.swarm import run_swarm_episodes
from uavnav.planners import PLANNERS, make_planner
from uavnav.planners.tracker import STATE_KEYS
from uavnav.sim.scenarios import make_scenario
from uavnav.sim.sensors import sector_units
from uavnav.sim.world import UNIT_HEADINGS, segment_closest_approach
from uavnav.swarm.core import SwarmAirspace
from uavnav.swarm.sharing import SharedEchoes, no_echoes

FAST = {"obstacle_speed": 40.0, "num_obstacles": 12}


def test_registered_sensor_only_and_sharing():
    p = make_planner("track-shared", "fast")
    assert "track-shared" in PLANNERS and p.name == "track-shared"
    assert p.uses_shared is True and p.uses_ground_truth is False
    assert make_planner("track", "fast").uses_shared is False


def test_a_world_without_other_uavs_flies_as_track():
    """One UAV in the swarm gets shared= with no echo every frame (and the single env none at all): track-shared's
    headings and tracks are track's, bit for bit."""
    kw = dict(episodes=6, seed=3, record=True, **FAST)
    alone = run_swarm_episodes(make_planner("track-shared", "fast"), "fast", 1, share_range=math.inf, **kw)
    plain = run_swarm_episodes(make_planner("track", "fast"), "fast", 1, **kw)
    for a, b in zip(alone, plain):
        np.testing.assert_array_equal(a["actions"], b["actions"])
        assert a["success"] == b["success"] and a["collisions"] == b["collisions"]
    # the planner's step with echo slots that hold nothing, against track's, on 4 worlds for 60 frames
    swarm = SwarmAirspace(make_scenario("fast", **FAST), 4, 2, "validation", share_range=math.inf)
    swarm.seed(5)
    obs = swarm.reset(np.arange(4)).reshape(8, -1)
    p, q = make_planner("track-shared", "fast"), make_planner("track", "fast")
    sp, sq = p.initial_state(8), q.initial_state(8)
    none = no_echoes(4, 2, 16).flat()
    for _ in range(60):
        a, sp = p.act(obs, sp, shared=none)
        b, sq = q.act(obs, sq)
        np.testing.assert_array_equal(a, b)
        for k in STATE_KEYS:
            np.testing.assert_array_equal(sp[k], sq[k])
        if not swarm.active.all():
            break
        obs = swarm.step(a.reshape(4, 2))[0].reshape(8, -1)


def _echoes(senders: list, obstacle: np.ndarray, uav: np.ndarray) -> SharedEchoes:
    """The echoes of a disc (radius 1) at ``obstacle`` by UAVs hovering at ``senders``, as sharing.py lays them out
    (the senders in order, 16 sectors each): the disc's surface reading along its sector's centre ray, relative to
    the receiver at ``uav``."""
    units = sector_units(16)
    m = 16 * len(senders)
    points, spread, valid = np.full((1, m, 2), np.nan), np.full((1, m), np.nan), np.zeros((1, m), dtype=bool)
    for i, sender in enumerate(senders):
        rel = obstacle - sender
        k = int(np.round(math.atan2(rel[1], rel[0]) / (2 * math.pi / 16))) % 16
        d = math.hypot(*rel) - 1.0
        j = 16 * i + k
        points[0, j], spread[0, j], valid[0, j] = sender + d * units[k] - uav, d * math.tan(math.pi / 16), True
    return SharedEchoes(points, spread, valid)


def test_far_echoes_warn_where_the_own_sensor_cannot():
    """The UAV flies east at its target, nothing within its own 100 m; an obstacle comes head-on, 240 m away at the
    start, at 40 m/frame, echoed (one frame late) by two UAVs hovering off its path. After two echoes (frame 2, the
    obstacle 150 m away) track-shared's clearance to the east is negative and it turns away, while track (its sensor
    empty) flies on east. The truth agrees: east flown straight hits the obstacle within 5 frames, track-shared's
    heading does not."""
    shared, plain = make_planner("track-shared", "fast"), make_planner("track", "fast")
    s_sh, s_pl = shared.initial_state(1), plain.initial_state(1)
    obs = np.concatenate([np.ones(16), [400.0 / (500 * math.sqrt(2)), 0.0]])[None]        # target 400 m east
    senders, uav = [np.array([200.0, 40.0]), np.array([215.0, -45.0])], np.zeros(2)
    obstacle = lambda k: np.array([240.0 - 40.0 * k, 0.0])                                # noqa: E731
    none = no_echoes(1, 3, 16).flat().rows(slice(0, 1))
    for k in range(3):                                         # frame k: the echoes of frame k - 1
        echoes = none if k == 0 else _echoes(senders, obstacle(k - 1), uav)
        clear, _ = shared.tracker(16).observe(obs, s_sh, shared=echoes)
        a_sh, s_sh = shared.act(obs, s_sh, shared=echoes)
        a_pl, s_pl = plain.act(obs, s_pl)
        if k < 2:
            assert a_sh[0] == a_pl[0] == 0                      # nothing to avoid yet: both fly east
            uav = uav + 5.0 * UNIT_HEADINGS[0]
            obs[0, 16] -= 5.0 / (500 * math.sqrt(2))
    assert math.hypot(*(obstacle(2) - uav)) > 140.0              # far beyond the own sensor's 100 m
    assert a_pl[0] == 0 and s_pl["trk_misses"][0].max() == -1                             # track: no track, east
    assert clear[0, 0] < 0.0 < clear.max()
    assert a_sh[0] != 0
    assert (s_sh["trk_misses"][0] >= 0).sum() == 1                                        # one track, both echoes
    assert np.hypot(*(s_sh["trk_x"][0, 0, 2:] - [-40.0, 0.0])) < 10.0                     # its velocity: westwards

    def closest(heading: int) -> float:                      # the UAV (at frame 2) flying heading for 5 frames
        rel0 = uav - obstacle(2)
        dv = 5.0 * UNIT_HEADINGS[heading] - np.array([-40.0, 0.0])
        return min(float(segment_closest_approach((rel0 + f * dv)[None, None], dv[None, None])[0, 0]) for f in range(5))
    assert closest(0) < 4.0 < closest(int(a_sh[0]))          # contact is 4 m (3 + 1): east hits, the turn does not


@pytest.fixture(scope="module")
def swarm_flight() -> dict:
    """Four UAVs of track-shared at 40 m/frame with share_range inf, 8 airspaces, 40 frames: per frame the tracks
    predicted to the next frame and the truth after the step (that frame)."""
    sc = make_scenario("fast", **FAST)
    swarm = SwarmAirspace(sc, 8, 4, "validation", share_range=math.inf)
    swarm.seed(17)
    obs = swarm.reset(np.arange(8)).reshape(32, -1)
    start = swarm.world.uav_pos_en2.reshape(32, 2).copy()
    p = make_planner("track-shared", "fast")
    state = p.initial_state(32)
    shared = no_echoes(8, 4, 16).flat()
    frames = []
    for _ in range(40):
        active = swarm.active.reshape(-1)
        a, state = p.act(obs, state, active=active, shared=shared)
        obs, _, _, _, info = swarm.step(a.reshape(8, 4))
        obs = obs.reshape(32, -1)
        shared = SharedEchoes(info["shared_points"], info["shared_spread"], info["shared_valid"]).flat()
        w = swarm.world
        frames.append({"active": active & swarm.active.reshape(-1), "x": state["trk_x"].copy(),
                       "used": state["trk_misses"] >= 0, "pos": start + state["trk_pos"],
                       "vel_var": state["trk_p"][:, :, 2, 2] + state["trk_p"][:, :, 3, 3],
                       "truth_pos": np.repeat(w.obs_pos_em2, 4, axis=0), "truth_vel": np.repeat(w.obs_vel_em2, 4, 0),
                       "uav": w.uav_pos_en2.reshape(32, 2).copy()})
    return {"frames": frames, "start": start}


def test_real_echoes_give_true_tracks_beyond_the_own_range(swarm_flight):
    """The tracks (predicted to the next frame, dead reckoning exact: start + trk_pos is the UAV) of obstacles beyond
    the UAV's own 100 m, which only shared echoes can give, lie on true obstacles (the next frame's truth) with
    their velocities, once their velocity is known (its variance below 2 x 5^2; a newborn track, at rest with
    velocity std 15, is two frames behind an obstacle: the echo is a frame old and the prediction a frame ahead).
    The position's error is mostly the echoes' bearing: a sector is 22.5 degrees, 20 m wide at 50 m."""
    far_err, far_vel, far = [], [], 0
    for f in swarm_flight["frames"]:
        assert np.allclose(f["pos"][f["active"]], f["uav"][f["active"]], atol=1e-6)
        for r in np.flatnonzero(f["active"]):
            xs = f["x"][r, f["used"][r]]
            xy = xs[:, :2] + swarm_flight["start"][r]
            settled = f["vel_var"][r, f["used"][r]] < 2 * 5.0 ** 2                       # velocity std < 5 m/frame
            beyond = (np.hypot(*(xy - f["uav"][r]).T) > 130.0) & settled
            far += int(beyond.sum())
            for x, p in zip(xs[beyond], xy[beyond]):
                d = np.hypot(*(f["truth_pos"][r] - p).T)
                j = int(np.argmin(d))
                far_err.append(d[j])
                far_vel.append(math.hypot(*(x[2:] - f["truth_vel"][r, j])))
    print(f"\n{far} settled tracks beyond 130 m: position error median {np.median(far_err):.1f} m, p75 "
          f"{np.percentile(far_err, 75):.1f}; velocity error median {np.median(far_vel):.1f} m/frame")
    assert far > 1000, "too few tracks beyond the own range"
    assert np.median(far_err) < 10.0 and np.percentile(far_err, 75) < 20.0
    assert np.median(far_vel) < 5.0


def test_shared_input_is_checked():
    front = make_planner("track-shared", "fast").tracker(16)
    st = front.initial_state(2)
    obs = np.ones((2, 18), np.float32)
    three = no_echoes(1, 3, 16).flat()                                 # 3 rows for 2 worlds
    with pytest.raises(ValueError, match=r"shared.points must be \(2, M, 2\)"):
        front.observe(obs, st, shared=three)
    bad = {"points": np.zeros((2, 5, 2)), "spread": np.zeros((2, 5)), "valid": np.zeros((2, 5), bool)}
    with pytest.raises(ValueError, match="not a multiple of the 16 sectors"):
        front.observe(obs, st, shared=bad)
    with pytest.raises(ValueError, match="shared.spread"):
        front.observe(obs, st, shared={**bad, "spread": np.zeros((2, 4)), "axis": np.zeros((2, 5, 2))})
    with pytest.raises(ValueError, match="shared.valid must be bool"):
        front.observe(obs, st, shared={**bad, "valid": np.zeros((2, 5)), "axis": np.zeros((2, 5, 2))})
    clear, mid = front.observe(obs, st, shared={**bad, "axis": np.zeros((2, 5, 2))})         # no valid point
    assert np.isposinf(clear).all() and mid.shared
