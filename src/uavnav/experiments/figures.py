"""The reports' figures (matplotlib, Agg; the failure gallery's grid with Pillow): each function draws one figure
from numbers it is given and saves it.

What goes into them is computed by :mod:`uavnav.experiments.report`; their tables and CSV files are
:mod:`uavnav.experiments.tables`.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from uavnav.experiments.results import is_planner, order

COLOURS = {"layered-rqn": "#d62728", "layered-rqn-paper": "#ff9896", "drqn": "#1f77b4", "drqn-paper": "#aec7e8",
           "ddqn": "#2ca02c", "ddqn-paper": "#98df8a", "dpqn": "#9467bd", "dpqn-paper": "#c5b0d5",
           "dqn": "#8c564b", "dqn-paper": "#c49c94",
           "sb3-recurrent-ppo": "#ff7f0e", "sb3-ppo": "#ffbb78", "sb3-qrdqn": "#dbdb8d",
           "oracle": "#000000", "vo": "#7f7f7f", "track": "#e377c2", "apf": "#bcbd22", "greedy": "#17becf"}
ZOOM = 90
"""Half the side, in pixels, of a failure-gallery panel (zoomed on the UAV)."""


def pyplot():
    """matplotlib.pyplot on the Agg backend with the reports' style."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plt.rcParams.update({"figure.dpi": 110, "axes.grid": True, "grid.alpha": 0.3, "font.size": 10,
                         "axes.spines.top": False, "axes.spines.right": False})
    return plt


def _save(plt, fig, path: Path) -> None:
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def fig5(path: Path, bands: dict[str, tuple], window: int, title: str) -> None:
    """Smoothed return per episode: {algorithm: (mean, lower, upper)} as a line and a band each."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(7.5, 4.2))
    for algo, (m, lo, hi) in bands.items():
        x = np.arange(1, len(m) + 1)
        ax.plot(x, m, color=COLOURS.get(algo), label=algo, lw=1.6)
        ax.fill_between(x, lo, hi, color=COLOURS.get(algo), alpha=0.18, lw=0)
    ax.set_xlabel("episode")
    ax.set_ylabel(f"accumulated reward per episode (moving average of {window})")
    ax.set_title(title)
    ax.legend(frameon=False, ncol=3)
    _save(plt, fig, path)


def eval_curves(path: Path, runs: dict[str, list[tuple[int, list[dict]]]], mark: float) -> None:
    """SR of the periodic evaluations against training wall time: {method: [(seed, evals.csv rows)]}."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(7.5, 4.2))
    for m in order(runs):
        for i, (_, rows) in enumerate(sorted(runs[m])):
            t = [r["train_wall_time"] / 60 for r in rows]
            ax.plot(t, [r["success_rate"] for r in rows], "o-", ms=3, color=COLOURS.get(m), alpha=0.85,
                    label=m if i == 0 else None)
    ax.axhline(mark, color="k", lw=0.8, ls="--")
    ax.set_xlabel("training wall time on this machine, evaluations excluded (min)")
    ax.set_ylabel("SR, Table 3 protocol")
    ax.set_ylim(0, 1)
    ax.legend(fontsize=8, loc="lower right")
    _save(plt, fig, path)


GALLERY_OFFSETS = (4, 1, 0)
"""The failure gallery's frames: this many frames before an episode's event."""


def failure_gallery(path: Path, panels: list[dict], title: str) -> None:
    """One row per re-flown episode (``panels``: {"episode", "frames", "centres", "event", "size"}): three frames,
    4 and 1 before its event (first collision or last frame) and at it, zoomed on the UAV at the event."""
    draw_tiles(path, gallery_tiles(panels), title)


def gallery_tiles(panels: list[dict]) -> list[list[tuple[np.ndarray, str]]]:
    """The pictures of :func:`failure_gallery` (numpy only): one row per panel of (zoomed frame, its title)."""
    rows = []
    for p in panels:
        e, frames, k = p["episode"], p["frames"], p["event"]
        cx, cy = int(p["centres"][k][0]), int(p["size"] - p["centres"][k][1])     # zoom on the UAV at the event
        row = []
        for f in (max(k - o, 0) for o in GALLERY_OFFSETS):
            x0 = min(max(cx - ZOOM, 0), frames[f].shape[1] - 2 * ZOOM)
            y0 = min(max(cy - ZOOM, 0), frames[f].shape[0] - 2 * ZOOM)
            row.append((frames[f][y0:y0 + 2 * ZOOM, x0:x0 + 2 * ZOOM],
                        f"episode {e['episode']} (CN {e['collisions']}), frame {f}"))
        rows.append(row)
    return rows


TILE_SCALE = 2
"""Each gallery picture drawn this many pixels a side per frame pixel (nearest neighbour)."""


def draw_tiles(path: Path, rows: list[list[tuple[np.ndarray, str]]], title: str) -> None:
    """A grid of pictures, each under its title (``rows``: :func:`gallery_tiles`), under ``title``: composed with
    Pillow (a tenth of what the same grid costs matplotlib), as a PNG."""
    from PIL import Image, ImageDraw, ImageFont

    pad, small, big = 12, ImageFont.load_default(size=14), ImageFont.load_default(size=17)
    tile = max(max(im.shape[0], im.shape[1]) for row in rows for im, _ in row) * TILE_SCALE
    cols = max(map(len, rows))
    head, label = 36, 24                                   # the title's band, each picture's title band
    canvas = Image.new("RGB", (pad + cols * (tile + pad), head + len(rows) * (label + tile + pad)), "white")
    draw = ImageDraw.Draw(canvas)
    draw.text((canvas.width // 2, head // 2), title, fill=(30, 30, 30), font=big, anchor="mm")
    for r, row in enumerate(rows):
        y = head + r * (label + tile + pad)
        for c, (image, name) in enumerate(row):
            x = pad + c * (tile + pad)
            big_image = np.repeat(np.repeat(np.ascontiguousarray(image), TILE_SCALE, 0), TILE_SCALE, 1)
            canvas.paste(Image.fromarray(big_image), (x, y + label))
            draw.text((x + tile // 2, y + label // 2), name, fill=(60, 60, 60), font=small, anchor="mm")
    path.parent.mkdir(parents=True, exist_ok=True)
    canvas.save(path)


def fig7(path: Path, cumulative: dict[str, np.ndarray], mutations: dict[str, list]) -> None:
    """(a) cumulative collisions per method over the episodes, (b) box plots of mutations per episode."""
    plt = pyplot()
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 4))
    for m, cm in cumulative.items():
        a1.plot(np.arange(1, len(cm) + 1), cm, color=COLOURS.get(m), label=m, lw=1.6)
    names = list(mutations)
    a2.boxplot([mutations[m] for m in names], showfliers=False)
    a2.set_xticks(range(1, len(names) + 1), names, rotation=30)
    a1.set_xlabel("episode")
    a1.set_ylabel("cumulative collisions (CN)")
    a1.set_title("Fig. 7(a): cumulative collisions")
    a1.legend(frameon=False, fontsize=8)
    a2.set_ylabel("mutations per episode (MN, turns > 45°)")
    a2.set_title("Fig. 7(b): mutation numbers")
    _save(plt, fig, path)


def fig6(path: Path, trajectories: dict[str, np.ndarray], first: dict | None) -> None:
    """Every method's trajectory of one episode; ``first`` (a recording): its obstacles, start and target."""
    from uavnav.sim.render import speed_colour

    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6.2, 6.2))
    for m, tr in trajectories.items():
        ax.plot(tr[:, 0], tr[:, 1], color=COLOURS.get(m), lw=1.6, label=m)
    if first is not None and "obstacles" in first:
        obs = np.array(first["obstacles"])                  # (T, M, 2)
        for j in range(obs.shape[1]):
            c = np.array(speed_colour(first["obstacle_speed"][j])) / 255
            ax.plot(obs[:, j, 0], obs[:, j, 1], color=c, lw=0.6, alpha=0.45)
            ax.scatter(obs[0, j, 0], obs[0, j, 1], color=c, s=14)
        tr = np.array(first["trajectory"])
        ax.scatter(*tr[0], marker="s", color="k", s=30, zorder=5, label="start")
        ax.scatter(*first["target_pos"], marker="*", color="g", s=120, zorder=5, label="target")
        if len(tr) > 100:
            ax.scatter(*tr[100], marker="x", color="k", s=30, zorder=5, label="target covered (frame 100)")
    ax.set_xlim(0, 500)
    ax.set_ylim(0, 500)
    ax.set_aspect("equal")
    ax.set_xlabel("x, m")
    ax.set_ylabel("y, m")
    ax.set_title("Fig. 6: one mixed episode flown by every method")
    ax.legend(frameon=False, fontsize=7, loc="upper left")
    _save(plt, fig, path)


def fig8(path: Path, sweeps: list[tuple[dict[str, list], str]], metrics: list[tuple[str, str]], title: str) -> None:
    """One row per sweep ({method: [(x, pooled indicators)]}, its x label), one column per indicator."""
    plt = pyplot()
    fig, axes = plt.subplots(2, 3, figsize=(12, 6.5))
    for row, (pts, xlabel) in enumerate(sweeps):
        for col, (key, ylabel) in enumerate(metrics):
            ax = axes[row, col]
            for m in order(pts):
                xs = sorted(pts[m], key=lambda t: t[0])
                ax.plot([x for x, _ in xs], [r[key] for _, r in xs], marker="o", ms=3, color=COLOURS.get(m),
                        label=m, lw=1.4, ls="--" if is_planner(m) else "-")
            ax.set_xlabel(xlabel)
            ax.set_ylabel(ylabel)
    axes[0, 2].legend(frameon=False, fontsize=7)
    fig.suptitle(title)
    _save(plt, fig, path)
