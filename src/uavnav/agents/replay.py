"""Experience replay: a uniform ring buffer, proportional prioritized replay on a sum tree, episode replay.

All buffers hold numpy arrays (one per field, first axis = slot) and write a whole vector-env step
(N transitions) at once. ``state_dict`` / ``load_state_dict`` give plain arrays + JSON for
safetensors checkpoints (nothing is pickled).
"""

from __future__ import annotations

from typing import Any

import numpy as np


class SumTree:
    """A power-of-two, float64 binary tree of priorities with vectorised update and prefix search.

    Leaves ``P .. 2P-1`` hold the priorities of slots ``0 .. P-1`` (P = capacity rounded up to a
    power of two); node k holds the sum (and, in ``mins``, the minimum) of its two children, so
    ``total`` is node 1. ``find(u)`` returns, for each u in [0, total), the slot i with
    cumsum[i-1] <= u < cumsum[i] (zero-priority slots are never returned).
    """

    def __init__(self, capacity: int) -> None:
        if capacity < 1:
            raise ValueError(f"capacity must be >= 1, got {capacity}")
        self.capacity = capacity
        self.size = 1 << max(0, (capacity - 1).bit_length())
        self.depth = self.size.bit_length() - 1
        self.sums = np.zeros(2 * self.size, dtype=np.float64)
        self.mins = np.full(2 * self.size, np.inf, dtype=np.float64)

    @property
    def total(self) -> float:
        """Sum of all priorities."""
        return float(self.sums[1])

    @property
    def min(self) -> float:
        """Smallest priority of the slots set so far (inf if none)."""
        return float(self.mins[1])

    def get(self, idx: np.ndarray) -> np.ndarray:
        """Priorities of slots ``idx``."""
        return self.sums[np.asarray(idx, dtype=np.int64) + self.size]

    def update(self, idx: np.ndarray, priorities: np.ndarray) -> None:
        """Set slots ``idx`` to ``priorities`` (>= 0) and refresh their ancestors, level by level."""
        idx = np.asarray(idx, dtype=np.int64)
        p = np.asarray(priorities, dtype=np.float64)
        if idx.size == 0:
            return
        if np.any(idx < 0) or np.any(idx >= self.capacity):
            raise IndexError("slot index out of range")
        if np.any(~np.isfinite(p)) or np.any(p < 0):
            raise ValueError("priorities must be finite and >= 0")
        node = idx + self.size
        self.sums[node] = p
        self.mins[node] = p
        node = np.unique(node >> 1)
        while node[0] >= 1:
            left = 2 * node
            self.sums[node] = self.sums[left] + self.sums[left + 1]
            self.mins[node] = np.minimum(self.mins[left], self.mins[left + 1])
            if node[0] == 1:
                break
            node = np.unique(node >> 1)

    def find(self, u: np.ndarray) -> np.ndarray:
        """Slots whose cumulative-priority interval contains each ``u`` (vectorised descent)."""
        u = np.array(u, dtype=np.float64, copy=True)
        node = np.ones(u.shape, dtype=np.int64)
        for _ in range(self.depth):
            left = 2 * node
            left_sum = self.sums[left]
            right = u >= left_sum
            u = np.where(right, u - left_sum, u)
            node = left + right
        slot = node - self.size
        # float round-off at an interval's right end can step past the last non-zero leaf
        bad = self.sums[node] <= 0.0
        if bad.any():
            nz = np.flatnonzero(self.sums[self.size:] > 0.0)
            if nz.size:
                pos = np.clip(np.searchsorted(nz, slot[bad]), 1, nz.size) - 1
                slot[bad] = nz[pos]
        return slot


class Replay:
    """Uniform experience replay: a ring of ``capacity`` transitions with named fields."""

    def __init__(self, capacity: int, fields: dict[str, tuple[tuple[int, ...], Any]]) -> None:
        self.capacity = int(capacity)
        self.fields = {k: (tuple(shape), np.dtype(dt)) for k, (shape, dt) in fields.items()}
        self.data = {k: np.zeros((self.capacity, *shape), dtype=dt) for k, (shape, dt) in self.fields.items()}
        self.ptr = 0
        self.size = 0
        self.added = 0

    def __len__(self) -> int:
        return self.size

    def add(self, batch: dict[str, np.ndarray]) -> np.ndarray:
        """Append the n transitions of ``batch`` (every field, first axis n); returns their slots."""
        n = len(next(iter(batch.values())))
        if set(batch) != set(self.fields):
            raise KeyError(f"replay fields {sorted(self.fields)}, got {sorted(batch)}")
        idx = (self.ptr + np.arange(n)) % self.capacity
        for k, v in batch.items():
            self.data[k][idx] = v
        self.ptr = int((self.ptr + n) % self.capacity)
        self.size = int(min(self.size + n, self.capacity))
        self.added += n
        return idx

    def recent(self, k: int) -> np.ndarray:
        """Slots of the k most recent transitions, newest first."""
        return (self.ptr - 1 - np.arange(k)) % self.capacity

    def sample_uniform(self, n: int, rng: np.random.Generator, exclude_newest: int = 0) -> np.ndarray:
        """n slots uniformly (with replacement), skipping the ``exclude_newest`` most recent ones."""
        avail = self.size - exclude_newest
        if avail <= 0:
            raise ValueError("not enough transitions to sample from")
        k = rng.integers(0, avail, size=n)
        return (self.ptr - 1 - exclude_newest - k) % self.capacity

    def get(self, idx: np.ndarray) -> dict[str, np.ndarray]:
        """The fields of slots ``idx``."""
        return {k: v[idx] for k, v in self.data.items()}

    # ---------------------------------------------------------------- checkpoints
    def state_dict(self) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        """(arrays, json meta) of the filled part; the arrays are views of the buffers (no 100k-row copies): write
        them before the replay changes."""
        arrays = {f"replay.{k}": v[: self.size] for k, v in self.data.items()}
        return arrays, {"ptr": self.ptr, "size": self.size, "added": self.added, "capacity": self.capacity}

    def load_state_dict(self, arrays: dict[str, np.ndarray], meta: dict[str, Any]) -> None:
        """Restore what state_dict returned."""
        if int(meta["capacity"]) != self.capacity:
            raise ValueError(f"replay capacity {meta['capacity']} in the checkpoint, {self.capacity} configured")
        size = int(meta["size"])
        for k, (shape, dt) in self.fields.items():
            a = arrays.get(f"replay.{k}")
            if a is None or a.shape != (size, *shape):
                raise ValueError(f"replay field {k!r} missing or of the wrong shape in the checkpoint")
            self.data[k][:size] = a.astype(dt, copy=False)
        self.ptr, self.size, self.added = int(meta["ptr"]), size, int(meta["added"])


class PrioritizedReplay(Replay):
    """Proportional prioritized replay (Schaul et al. 2016) on a :class:`SumTree`.

    Leaf i holds p_i^alpha with p_i = |TD error_i| + eps; a new transition gets the largest p seen
    so far, so it is replayed at least once soon. ``sample`` draws one slot per equal stratum of
    the total and returns IS weights w_i = (size * P(i))^-beta / max_j w_j, the max taken over the
    whole buffer (via the tree's minimum), so weights are in (0, 1].
    """

    def __init__(self, capacity: int, fields: dict[str, tuple[tuple[int, ...], Any]], alpha: float,
                 eps: float) -> None:
        super().__init__(capacity, fields)
        self.alpha, self.eps = float(alpha), float(eps)
        self.tree = SumTree(self.capacity)
        self.max_priority = 1.0

    def add(self, batch: dict[str, np.ndarray]) -> np.ndarray:
        idx = super().add(batch)
        self.tree.update(idx, np.full(len(idx), self.max_priority ** self.alpha))
        return idx

    def sample(self, n: int, beta: float, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """(slots (n,), IS weights (n,) float32): stratified proportional sampling."""
        total = self.tree.total
        seg = total / n
        u = (np.arange(n) + rng.random(n)) * seg
        u = np.minimum(u, np.nextafter(total, 0.0))
        idx = self.tree.find(u)
        p = self.tree.get(idx) / total
        p_min = self.tree.min / total
        w = (self.size * p) ** (-beta) / (self.size * p_min) ** (-beta)
        return idx, w.astype(np.float32)

    def update_priorities(self, idx: np.ndarray, td_abs: np.ndarray) -> None:
        """p_i <- |TD error_i| + eps for the sampled slots."""
        p = np.abs(np.asarray(td_abs, dtype=np.float64)) + self.eps
        self.max_priority = max(self.max_priority, float(p.max()))
        self.tree.update(idx, p ** self.alpha)

    def state_dict(self) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        arrays, meta = super().state_dict()
        arrays["replay.priority"] = self.tree.get(np.arange(self.size))
        meta.update(max_priority=self.max_priority)
        return arrays, meta

    def load_state_dict(self, arrays: dict[str, np.ndarray], meta: dict[str, Any]) -> None:
        super().load_state_dict({k: v for k, v in arrays.items() if k != "replay.priority"}, meta)
        pr = arrays.get("replay.priority")
        if pr is None or pr.shape != (self.size,):
            raise ValueError("replay priorities missing or of the wrong shape in the checkpoint")
        self.tree = SumTree(self.capacity)
        self.tree.update(np.arange(self.size), pr)
        self.max_priority = float(meta["max_priority"])


class EpisodeReplay:
    """Whole episodes for DRQN, stored contiguously in a ring of ``capacity`` frames.

    An episode enters when it ends (``add_episode``); an episode that would wrap starts again at
    slot 0, and episodes overwritten by a new one are dropped. ``sample_windows`` draws episodes
    uniformly and, in each, a random window of up to ``length`` frames (Hausknecht & Stone's
    bootstrapped random updates), returned padded with a validity mask.
    """

    def __init__(self, capacity: int, fields: dict[str, tuple[tuple[int, ...], Any]]) -> None:
        self.capacity = int(capacity)
        self.fields = {k: (tuple(shape), np.dtype(dt)) for k, (shape, dt) in fields.items()}
        self.data = {k: np.zeros((self.capacity, *shape), dtype=dt) for k, (shape, dt) in self.fields.items()}
        self.starts: list[int] = []
        self.lengths: list[int] = []
        self.ptr = 0
        self.frames = 0

    def __len__(self) -> int:
        return self.frames

    @property
    def num_episodes(self) -> int:
        """Episodes held."""
        return len(self.starts)

    def add_episode(self, episode: dict[str, np.ndarray]) -> None:
        """Store one finished episode (every field, first axis = its frames)."""
        n = len(next(iter(episode.values())))
        if n == 0:
            return
        if n > self.capacity:
            episode = {k: v[-self.capacity:] for k, v in episode.items()}
            n = self.capacity
        if self.ptr + n > self.capacity:
            self.ptr = 0
        lo, hi = self.ptr, self.ptr + n
        keep = [(s, ln) for s, ln in zip(self.starts, self.lengths) if s + ln <= lo or s >= hi]
        self.starts = [s for s, _ in keep]
        self.lengths = [ln for _, ln in keep]
        for k, v in episode.items():
            self.data[k][lo:hi] = v
        self.starts.append(lo)
        self.lengths.append(n)
        self.frames = int(sum(self.lengths))
        self.ptr = hi % self.capacity

    def sample_windows(self, n: int, length: int, rng: np.random.Generator) -> tuple[dict[str, np.ndarray], np.ndarray]:
        """(fields (n, length, ...), mask (n, length) bool): random windows of random episodes."""
        if not self.starts:
            raise ValueError("no episodes to sample from")
        e = rng.integers(0, len(self.starts), size=n)
        starts = np.asarray(self.starts)[e]
        lens = np.asarray(self.lengths)[e]
        win = np.minimum(lens, length)
        off = (rng.random(n) * (lens - win + 1)).astype(np.int64)
        t = np.arange(length)
        mask = t[None, :] < win[:, None]
        idx = starts[:, None] + off[:, None] + np.where(mask, t[None, :], 0)
        return {k: v[idx] for k, v in self.data.items()}, mask

    def state_dict(self) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        """(arrays, json meta); the arrays are the buffers themselves: write them before the replay changes."""
        arrays = {f"replay.{k}": v for k, v in self.data.items()}
        return arrays, {"starts": list(self.starts), "lengths": list(self.lengths), "ptr": self.ptr,
                        "capacity": self.capacity}

    def load_state_dict(self, arrays: dict[str, np.ndarray], meta: dict[str, Any]) -> None:
        """Restore what state_dict returned."""
        if int(meta["capacity"]) != self.capacity:
            raise ValueError(f"replay capacity {meta['capacity']} in the checkpoint, {self.capacity} configured")
        for k, (shape, dt) in self.fields.items():
            a = arrays.get(f"replay.{k}")
            if a is None or a.shape != (self.capacity, *shape):
                raise ValueError(f"replay field {k!r} missing or of the wrong shape in the checkpoint")
            self.data[k][:] = a.astype(dt, copy=False)
        self.starts = [int(s) for s in meta["starts"]]
        self.lengths = [int(x) for x in meta["lengths"]]
        self.ptr = int(meta["ptr"])
        self.frames = int(sum(self.lengths))
