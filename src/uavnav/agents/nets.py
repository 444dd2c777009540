"""Q-networks (an MLP and the paper's 2-layer LSTM), soft updates, losses and optimizers.

The recurrent state of an :class:`LSTMQ` for a batch of B is one tensor of shape (B, 2 * layers,
hidden): rows ``0..layers-1`` are h of each layer, ``layers..2*layers-1`` are c. That one layout is
what the acting state holds, what replay stores per transition and what an update starts from, so
acting and training share one state semantics (``step``). ``unroll`` runs whole sequences with
``nn.LSTM`` (same weights, same gate order) for DRQN.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn


class MLPQ(nn.Module):
    """Q(x) = MLP(x): ReLU hidden layers, one linear output per action."""

    def __init__(self, in_dim: int, hidden: tuple[int, ...], out_dim: int) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        d = in_dim
        for h in hidden:
            layers += [nn.Linear(d, h), nn.ReLU()]
            d = h
        layers.append(nn.Linear(d, out_dim))
        self.net = nn.Sequential(*layers)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x)


class LSTMQ(nn.Module):
    """Q(x_t | state) = Linear(h_t), with h_t from a stacked LSTM (the paper: 2 layers x 120 cells)."""

    def __init__(self, in_dim: int, hidden: int, layers: int, out_dim: int) -> None:
        super().__init__()
        self.hidden, self.layers = hidden, layers
        self.lstm = nn.LSTM(in_dim, hidden, num_layers=layers, batch_first=True)
        self.head = nn.Linear(hidden, out_dim)

    def zero_state(self, n: int) -> torch.Tensor:
        """The state at an episode start: zeros of shape (n, 2 * layers, hidden)."""
        return torch.zeros(n, 2 * self.layers, self.hidden)

    def step(self, x: torch.Tensor, state: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """One frame: (Q (B, out), next state (B, 2L, H)) from input (B, in) and state (B, 2L, H)."""
        h, nxt = self.cells(x, state)
        return self.q_from(h, x), nxt

    def next_state(self, x: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
        """The next state of :meth:`step` (B, 2L, H) alone, without the head: the same floats."""
        return self.cells(x, state)[1]

    def cells(self, x: torch.Tensor, state: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """One frame of the LSTM layers: (the top layer's h (B, H), next state (B, 2L, H))."""
        L, lstm = self.layers, self.lstm
        hs, cs = [], []
        inp = x
        for k in range(L):
            w_ih, w_hh = getattr(lstm, f"weight_ih_l{k}"), getattr(lstm, f"weight_hh_l{k}")
            b = getattr(lstm, f"bias_ih_l{k}") + getattr(lstm, f"bias_hh_l{k}")
            gates = torch.addmm(b, inp, w_ih.t()) + state[:, k] @ w_hh.t()
            i, f, g, o = gates.chunk(4, dim=1)
            c = torch.sigmoid(f) * state[:, L + k] + torch.sigmoid(i) * torch.tanh(g)
            h = torch.sigmoid(o) * torch.tanh(c)
            hs.append(h)
            cs.append(c)
            inp = h
        return inp, torch.stack(hs + cs, dim=1)

    def q_from(self, h: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
        """Q from the top LSTM layer's output h (B, H) and the frame's input x (B, in)."""
        return self.head(h)

    def unroll(self, x: torch.Tensor, state: torch.Tensor | None = None) -> torch.Tensor:
        """Q for every frame of sequences x (B, T, in) from ``state`` (zeros if None): (B, T, out)."""
        if state is None:
            y, _ = self.lstm(x)
        else:
            L = self.layers
            h0 = state[:, :L].transpose(0, 1).contiguous()
            c0 = state[:, L:].transpose(0, 1).contiguous()
            y, _ = self.lstm(x, (h0, c0))
        b, t = x.shape[:2]
        return self.q_from(y.reshape(b * t, -1), x.reshape(b * t, -1)).reshape(b, t, -1)


class HeadingLSTMQ(LSTMQ):
    """An LSTMQ whose head scores every heading with one shared MLP on the frame seen *from* that heading.

    Input layout: 16 rangefinder readings, target distance, target bearing / pi, then optionally the
    16 readings' change since the last frame. For heading a the head sees [h_t, z_a] with
    z_a = (readings and changes rolled so that sector a comes first, target distance, cos and sin of
    the bearing relative to heading a): what makes a heading good or bad is learnt once for all 16
    (the sensor ring is symmetric under rotation), instead of 16 times from rare events.

    ``num_sectors`` S (default: out_dim, the paper's 16 readings for 16 headings): with S readings
    the ring is rolled so that sector round(a * S / out_dim) comes first for heading a (exact
    rotation when S is a multiple of out_dim; the nearest sector otherwise).

    ``history`` K > 0: the input also ends with the readings of the K previous frames (K x S, newest
    first) and the K previous flown headings (K x 16 one-hots); both are rolled to heading a too (the
    readings like the readings, the headings by a), so the head sees how the ring moved and how the
    UAV moved, from each heading's point of view. ``heading_rings`` R > 0: then R more 16-wide rings
    indexed by heading (e.g. a tracker's clearance of each heading), rolled by heading.
    """

    def __init__(self, in_dim: int, hidden: int, layers: int, out_dim: int, head_hidden: int = 64,
                 num_sectors: int | None = None, history: int = 0, heading_rings: int = 0) -> None:
        super().__init__(in_dim, hidden, layers, out_dim)
        n = out_dim
        ns = n if num_sectors is None else int(num_sectors)
        self.history = int(history)
        self.rings = int(heading_rings)
        extra = self.history * (ns + n) + self.rings * n    # past readings, past flown headings, heading rings
        if in_dim - extra not in (ns + 2, 2 * ns + 2):
            raise ValueError(f"HeadingLSTMQ with num_sectors={ns}, history={self.history} and "
                             f"heading_rings={self.rings} needs "
                             f"{ns + 2 + extra} or {2 * ns + 2 + extra} inputs, got {in_dim}")
        self.n, self.ns, self.delta = n, ns, in_dim - extra == 2 * ns + 2
        self.base = in_dim - extra
        z_dim = ns * (2 if self.delta else 1) + extra + 3
        self.head = nn.Linear(hidden, head_hidden)            # the h part of the first layer
        self.head_z = nn.Linear(z_dim, head_hidden, bias=False)
        self.head_out = nn.Linear(head_hidden, 1)
        k = torch.arange(n)
        first = (2 * k * ns + n) // (2 * n)               # heading a's sector: round(a * ns / n) (= a at ns = n)
        self.register_buffer("roll_idx", (first[:, None] + torch.arange(ns)[None, :]) % ns,
                             persistent=False)             # [a, j] = first[a] + j
        self.register_buffer("act_idx", (k[:, None] + k[None, :]) % n, persistent=False)   # [a, j] = a + j
        self.register_buffer("angles", 2 * math.pi * k.float() / n, persistent=False)

    def local_view(self, x: torch.Tensor) -> torch.Tensor:
        """z (B, n, z_dim): the frame seen from each heading."""
        n, ns = self.n, self.ns
        parts = [x[:, :ns][:, self.roll_idx]]
        if self.delta:
            parts.append(x[:, ns + 2:2 * ns + 2][:, self.roll_idx])
        at = self.base
        for _ in range(self.history):                      # past readings, rolled like the readings
            parts.append(x[:, at:at + ns][:, self.roll_idx])
            at += ns
        for _ in range(self.history + self.rings):         # past flown headings and rings, rolled by heading
            parts.append(x[:, at:at + n][:, self.act_idx])
            at += n
        d = x[:, ns:ns + 1]
        seen = (d >= 0).float()
        rel = x[:, ns + 1:ns + 2] * math.pi - self.angles[None, :]            # bearing - heading (B, n)
        parts += [d[:, None].expand(-1, n, 1), (torch.cos(rel) * seen)[..., None], (torch.sin(rel) * seen)[..., None]]
        return torch.cat(parts, dim=2)

    def q_from(self, h: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
        hid = torch.relu(self.head(h)[:, None, :] + self.head_z(self.local_view(x)))
        return self.head_out(hid)[..., 0]


def num_params(net: nn.Module) -> int:
    """Number of trainable parameters."""
    return sum(p.numel() for p in net.parameters())


@torch.no_grad()
def soft_update(target: nn.Module, source: nn.Module, keep: float) -> None:
    """target <- keep * target + (1 - keep) * source (the paper's soft update ratio is ``keep``)."""
    torch._foreach_lerp_(list(target.parameters()), list(source.parameters()), 1.0 - keep)   # one pass


def td_loss(q: torch.Tensor, target: torch.Tensor, delta: float,
            weights: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """(loss, TD error) of the clipped TD loss: Huber with threshold ``delta``, optionally IS-weighted.

    The gradient of each sample's loss w.r.t. Q is clip(target - Q, -delta, delta) (times its weight):
    Mnih et al.'s error clipping, and the "clipped loss" of the Packed Network.
    """
    err = target - q
    if weights is None:
        return F.huber_loss(q, target, reduction="mean", delta=delta), err.detach()
    return (F.huber_loss(q, target, reduction="none", delta=delta) * weights).mean(), err.detach()


def adam(params, lr: float) -> torch.optim.Adam:
    """Adam (the paper's optimizer), fused on CPU where available (same math, ~2x faster steps)."""
    params = list(params)
    try:
        return torch.optim.Adam(params, lr=lr, fused=True)
    except (RuntimeError, TypeError):  # pragma: no cover - old torch
        return torch.optim.Adam(params, lr=lr)


def optimise(opt, loss, params, max_norm: float) -> None:
    """One optimiser step on ``loss``: clear the gradients, back-propagate, clip the global norm, step."""
    opt.zero_grad(set_to_none=True)
    loss.backward()
    clip_grads(params, max_norm)
    opt.step()


def clip_grads(params, max_norm: float) -> None:
    """Clip the global gradient norm (no-op for max_norm == 0)."""
    if max_norm > 0:
        torch.nn.utils.clip_grad_norm_(params, max_norm, foreach=True)
