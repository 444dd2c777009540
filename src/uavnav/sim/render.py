"""Pictures of the airspace: RGB frames (pygame surfaces, no display needed), a window, animations.

Colours follow the paper's Fig. 1 and Fig. 6: obstacles red (fastest, >= 20 m/frame), orange
(>= 10 m/frame) and yellow (slowest); the UAV blue with its trail; the target green, drawn as a
hollow grey ring while it is covered (GPS loss); optional rangefinder rays.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
import pygame  # noqa: E402

from uavnav.sim.sensors import sector_units  # noqa: E402

BACKGROUND = (250, 250, 246)
GRID = (232, 232, 226)
UAV = (30, 90, 200)
TRAIL = (90, 140, 230)
TARGET = (20, 160, 60)
COVERED = (150, 150, 150)
RAY = (170, 200, 240)
TEXT = (40, 40, 40)


def speed_colour(speed: float) -> tuple[int, int, int]:
    """Red for the fastest class (>= 20 m/frame), orange (>= 10), yellow for the slowest."""
    if speed >= 20.0:
        return (220, 40, 40)
    if speed >= 10.0:
        return (245, 150, 30)
    return (235, 205, 40)


_font: pygame.font.Font | None = None


def _get_font() -> pygame.font.Font | None:
    global _font
    if _font is None:
        try:
            pygame.font.init()
            _font = pygame.font.Font(None, 20)
        except Exception:  # a pygame build without fonts still draws everything else
            return None
    return _font


def _canvas(size: float, scale: float) -> tuple[pygame.Surface, Callable[[Any], tuple[int, int]]]:
    """A new (size*scale)^2 surface with the 100 m grid, and the map from metres (y up) to its pixels."""
    px = int(round(size * scale))
    surf = pygame.Surface((px, px))
    surf.fill(BACKGROUND)

    def to_px(p: Any) -> tuple[int, int]:
        return int(round(p[0] * scale)), int(round((size - p[1]) * scale))

    for g in range(0, int(size) + 1, 100):
        pygame.draw.line(surf, GRID, to_px((g, 0)), to_px((g, size)))
        pygame.draw.line(surf, GRID, to_px((0, g)), to_px((size, g)))
    return surf, to_px


def _pixels(points: Any, size: float, scale: float) -> list[tuple[int, int]]:
    """The pixels of many points (k, 2) in metres at once: each what ``_canvas``'s ``to_px`` gives for it (the
    same products, rounded half to even like ``round``)."""
    a = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    x = np.rint(a[:, 0] * scale).astype(np.int64).tolist()
    y = np.rint((size - a[:, 1]) * scale).astype(np.int64).tolist()
    return list(zip(x, y))


def _obstacles(surf: pygame.Surface, snapshot: dict, scale: float) -> None:
    """Every obstacle in its speed's colour, with its velocity as a line."""
    pos = np.asarray(snapshot["obstacle_pos"], dtype=np.float64)
    centres = _pixels(pos, snapshot["size"], scale)
    tips = _pixels(pos + snapshot["obstacle_vel"], snapshot["size"], scale)
    for p, tip, r, sp in zip(centres, tips, snapshot["obstacle_radius"], snapshot["obstacle_speed"]):
        c = speed_colour(float(sp))
        pygame.draw.line(surf, c, p, tip, 1)
        pygame.draw.circle(surf, c, p, max(int(round(r * scale)), 4))


def draw(snapshot: dict, trail: Sequence[np.ndarray] | np.ndarray | None = None,
         readings: np.ndarray | None = None, covered: bool = False, caption: str = "",
         scale: float = 1.0) -> pygame.Surface:
    """Draw one snapshot (DESIGN.md keys) on a new surface of (size*scale)^2 pixels.

    ``readings``: the num_sectors normalised rangefinder readings (not the whole observation); one
    ray is drawn per sector, along its centre 2*pi*k/num_sectors.
    """
    surf, to_px = _canvas(snapshot["size"], scale)
    uav = snapshot["uav_pos"]
    if readings is not None:
        rng = snapshot.get("sensor_range", 100.0)
        r_k = np.asarray(readings, dtype=np.float64).ravel()       # one ray per sector, any sector count
        units = sector_units(len(r_k))
        for k, r in enumerate(r_k):
            end = uav + rng * float(r) * units[k]
            pygame.draw.line(surf, RAY, to_px(uav), to_px(end))
    tgt = snapshot["target_pos"]
    tr = max(int(round(snapshot["target_radius"] * scale)), 4)
    if covered:
        pygame.draw.circle(surf, COVERED, to_px(tgt), tr + 2, width=2)
    else:
        pygame.draw.circle(surf, TARGET, to_px(tgt), tr)
    if trail is not None and len(trail) > 1:
        pygame.draw.lines(surf, TRAIL, False, _pixels(trail, snapshot["size"], scale), 2)
    _obstacles(surf, snapshot, scale)
    pygame.draw.circle(surf, UAV, to_px(uav), max(int(round(snapshot["uav_radius"] * scale)), 4))
    font = _get_font()
    if font is not None:
        text = f"frame {snapshot['frame']}" + ("  target covered" if covered else "")
        if caption:
            text = caption + "  " + text
        surf.blit(font.render(text, True, TEXT), (6, 6))
    return surf


SWARM_COLOURS = ((30, 90, 200), (200, 60, 160), (20, 150, 150), (120, 70, 200), (200, 110, 30), (60, 60, 60),
                 (0, 120, 60), (150, 90, 60))
"""The UAVs' colours in a swarm drawing (UAV u: ``SWARM_COLOURS[u % 8]``); a trail is drawn a little lighter."""


def _lighter(c: tuple[int, int, int]) -> tuple[int, int, int]:
    return tuple(int(v + 0.35 * (255 - v)) for v in c)


def draw_swarm(snapshot: dict, trails: Sequence[np.ndarray], covered: bool = False, caption: str = "",
               scale: float = 1.0) -> pygame.Surface:
    """Draw one snapshot of a swarm airspace (:meth:`uavnav.swarm.world.SwarmWorld.snapshot`: one row per UAV of
    ``uav_pos`` and ``target_pos``, and ``active``): UAV u, its trail (``trails[u]``, (k, 2) centres) and its target
    in its own colour (:data:`SWARM_COLOURS`); a UAV that has left is drawn as a ring."""
    surf, to_px = _canvas(snapshot["size"], scale)
    tr = max(int(round(snapshot["target_radius"] * scale)), 4)
    ur = max(int(round(snapshot["uav_radius"] * scale)), 4)
    for u, (pos, tgt, flying) in enumerate(zip(snapshot["uav_pos"], snapshot["target_pos"], snapshot["active"])):
        c = SWARM_COLOURS[u % len(SWARM_COLOURS)]
        pygame.draw.circle(surf, COVERED if covered else c, to_px(tgt), tr + 2, width=2)
        if len(trails[u]) > 1:
            pygame.draw.lines(surf, _lighter(c), False, _pixels(trails[u], snapshot["size"], scale), 2)
        pygame.draw.circle(surf, c, to_px(pos), ur, width=0 if flying else 2)
    _obstacles(surf, snapshot, scale)
    font = _get_font()
    if font is not None:
        text = f"frame {snapshot['frame']}  {int(np.sum(snapshot['active']))}/{len(snapshot['active'])} flying"
        text = (caption + "  " + text if caption else text) + ("  targets covered" if covered else "")
        surf.blit(font.render(text, True, TEXT), (6, 6))
    return surf


def to_array(surf: pygame.Surface) -> np.ndarray:
    """(H, W, 3) uint8 copy of a surface."""
    w, h = surf.get_size()
    return np.frombuffer(pygame.image.tobytes(surf, "RGB"), dtype=np.uint8).reshape(h, w, 3).copy()


class Window:
    """A pygame window that shows frames at a fixed rate."""

    def __init__(self, size_px: int, fps: int = 30, title: str = "uavnav") -> None:
        pygame.display.init()
        self.screen = pygame.display.set_mode((size_px, size_px))
        pygame.display.set_caption(title)
        self.clock = pygame.time.Clock()
        self.fps = fps

    def show(self, surf: pygame.Surface) -> None:
        """Blit a frame, process window events, and wait for the frame rate."""
        pygame.event.pump()
        self.screen.blit(surf, (0, 0))
        pygame.display.flip()
        self.clock.tick(self.fps)

    def close(self) -> None:
        """Close the window."""
        pygame.display.quit()


def save_animation(frames: Sequence[np.ndarray], path: str | Path, fps: int = 20) -> Path:
    """Write frames (H, W, 3 uint8) to a GIF (or any format imageio knows by the suffix)."""
    import imageio.v2 as imageio

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.suffix.lower() == ".gif":
        _save_gif(list(frames), path, fps)
    else:
        imageio.mimsave(path, list(frames), fps=fps)
    return path


def _save_gif(frames: list[np.ndarray], path: Path, fps: int) -> None:
    """A looping GIF with one 256-colour palette for every frame, taken from up to 8 frames spread over the clip
    (quantizing each frame on its own costs about 10x more for the same picture). Each frame after the first keeps
    only what changed since the one before: its unchanged pixels are an unused palette index made transparent, and
    Pillow writes just the box around the rest (its own ``optimize`` does the same after remapping every frame to
    a palette of its own, which costs more than the rest of the writing); a frame that changes nothing lengthens
    the one before."""
    from PIL import Image

    if not frames:
        raise ValueError("save_animation needs at least one frame")
    sample = frames[::max(1, len(frames) // 8)][:8]
    palette = Image.fromarray(np.concatenate(sample, axis=0)).quantize(256, method=Image.Quantize.MEDIANCUT)
    quantized = [Image.fromarray(np.ascontiguousarray(f)).quantize(palette=palette, dither=Image.Dither.NONE)
                 for f in frames]
    clear = unused_index([im.histogram() for im in quantized])
    kept, durations = delta_frames(np.stack([np.asarray(im) for im in quantized]), clear, round(1000.0 / fps))
    images = [Image.fromarray(a, "P") for a in kept]
    for im in images:
        im.putpalette(palette.getpalette())
    extra = {} if clear is None else {"optimize": False, "transparency": clear}
    images[0].save(path, save_all=True, append_images=images[1:], duration=durations, loop=0, **extra)


def unused_index(histograms: Sequence[Sequence[int]]) -> int | None:
    """The first palette index that no frame draws (``histograms``: each frame's 256 counts), or None where every
    one is drawn."""
    free = np.flatnonzero(np.sum(histograms, axis=0) == 0)
    return int(free[0]) if len(free) else None


def delta_frames(index: np.ndarray, clear: int | None, step: int) -> tuple[list[np.ndarray], list[int]]:
    """The frames (T, H, W) of palette indices as the GIF keeps them, and each one's milliseconds: with ``clear``
    (an index no frame draws), each frame after the first has the pixels that did not change since the one before
    set to ``clear`` (transparent: the frame before shows through), and a frame equal to the one before lengthens
    it instead; without, the frames whole."""
    if clear is None:
        return list(index), [step] * len(index)
    kept, durations = [index[0]], [step]
    for prev, cur in zip(index[:-1], index[1:]):
        same = cur == prev
        if same.all():
            durations[-1] += step
            continue
        kept.append(np.where(same, np.uint8(clear), cur))
        durations.append(step)
    return kept, durations
