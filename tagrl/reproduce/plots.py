"""The experiments' figures (matplotlib, Agg: files only, no display)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from tagrl.results.stats import band, t_ci

COLOURS = {"TAGRL": "tab:orange", "OC-MAPPO": "tab:blue", "RLlib PPO": "tab:green",
           "OC-MAPPO-matched-samples": "tab:cyan", "OC-MAPPO-matched-updates": "tab:olive",
           "sweep": "tab:gray", "greedy": "tab:purple", "random": "tab:brown"}


def learning_curves(path: Path, panels: Sequence[tuple[str, str]],
                    series: dict[str, list[tuple[list[float], list[float], list[float]]]],
                    levels: dict[str, float], title: str,
                    y_label: str = "return (mean of the last E episodes)") -> None:
    """Return vs each x of `panels` ((key, label): "wall_s" / "env_steps" / "update"), mean
    and a one-sigma band (in its line's colour) over the repeats of each series (repeat =
    {key: xs, "return": ys}), the baselines in `levels` as horizontal lines."""
    fig, axes = plt.subplots(1, len(panels), figsize=(6 * len(panels), 4), squeeze=False)
    for ax, (key, label) in zip(axes[0], panels, strict=True):
        for name, repeats in series.items():
            if not repeats:
                continue
            curves = [(r[key], r["return"]) for r in repeats if r[key]]
            if not curves:
                continue
            grid = np.linspace(0, max(c[0][-1] for c in curves), 200)
            mean, lo, hi = band(curves, grid)
            colour = COLOURS.get(name)  # else the colour cycle (one series per setting)
            (line,) = ax.plot(grid, mean, label=f"{name} (n={len(curves)})", color=colour)
            ax.fill_between(grid, lo, hi, alpha=0.25, color=line.get_color())
        for name, value in levels.items():
            ax.axhline(value, ls="--", lw=1, color=COLOURS.get(name), label=name)
        ax.set_xlabel(label)
        ax.set_ylabel(y_label)
        ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def score_grid(path: Path, rows: list[dict], x_key: str, x_label: str, title: str,
               panel_key: str | None = None, panel_label: str = "", log_x: bool = False,
               score: str = "score", score_label: str = "held-out return") -> None:
    """rows[score] vs `x_key`, one panel per value of `panel_key`, a line per method with the
    95% t-interval over its seeds as error bars; a run that would not fit in memory is drawn
    as an x at the bottom, labelled with its plan."""
    panels = sorted({r[panel_key] for r in rows}) if panel_key else [None]
    methods = list(dict.fromkeys(r["method"] for r in rows))
    fig, axes = plt.subplots(1, len(panels), figsize=(4.5 * len(panels), 3.8), squeeze=False)
    for ax, value in zip(axes[0], panels, strict=True):
        for method in methods:
            cells = sorted((r for r in rows if r["method"] == method
                            and (panel_key is None or r[panel_key] == value)),
                           key=lambda r: r[x_key])
            ok = [r for r in cells if r["status"] == "ok"]
            colour = COLOURS.get(method)
            if ok:
                xs = sorted({r[x_key] for r in ok})
                cis = [t_ci([r[score] for r in ok if r[x_key] == x]) for x in xs]
                means = np.array([c[0] for c in cis])
                err = np.array([[c[0] - c[1] for c in cis], [c[2] - c[0] for c in cis]])
                ax.errorbar(xs, means, yerr=err, fmt="o-", capsize=3, color=colour,
                            label=method)
            for r in cells:
                if r["status"] == "out_of_memory":
                    ax.plot([r[x_key]], [0], "x", ms=10, mew=2, color=colour)
                    ax.annotate(f"{method}: out of memory\n({r['planned_bytes'] / 2**30:.1f} "
                                "GiB planned)", (r[x_key], 0), fontsize=7, color=colour,
                                xytext=(-60, 12), textcoords="offset points")
        if log_x:
            ax.set_xscale("log", base=2)
        ax.set_xticks(sorted({r[x_key] for r in rows}), [str(v) for v in
                                                          sorted({r[x_key] for r in rows})])
        ax.set_xlabel(x_label)
        ax.set_ylabel(score_label)
        if panel_key:
            ax.set_title(f"{panel_label} = {value}")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def trajectory(path_png: Path, path_gif: Path, tpm: np.ndarray, pos: np.ndarray,
               heading: np.ndarray, snapshots: Sequence[int], title: str) -> None:
    """Figs. 8-10: tpm[T+1, H, W], pos[T+1, N, 2], heading[T+1, N] of one episode. The PNG
    has the paths over the initial map coloured by time, then the map at each snapshot step
    with the paths so far and heading arrows; the GIF animates every step."""
    steps, n = pos.shape[0] - 1, pos.shape[1]
    h, w = tpm.shape[1:]
    fig, axes = plt.subplots(1, 1 + len(snapshots), figsize=(3.6 * (1 + len(snapshots)), 3.8))
    ax = axes[0]
    ax.imshow(tpm[0], origin="lower", extent=(0, w, 0, h), cmap="viridis")
    for u in range(n):
        pts = pos[:, u]
        paths = ax.scatter(pts[:, 0], pts[:, 1], c=np.arange(steps + 1), cmap="autumn", s=4)
    ax.set_title(f"paths, t = 0..{steps}")
    fig.colorbar(paths, ax=ax, label="time step", fraction=0.046)
    for ax, t in zip(axes[1:], snapshots, strict=True):
        image = _frame(ax, tpm[t], pos[: t + 1], heading[t], w, h)
        ax.set_title(f"TPM at t = {t}")
        fig.colorbar(image, ax=ax, label="target probability", fraction=0.046)
    for ax in axes:
        ax.set_xlabel("x (cells)")
        ax.set_ylabel("y (cells)")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path_png, dpi=100)
    plt.close(fig)

    from matplotlib.animation import FuncAnimation, PillowWriter

    fig, ax = plt.subplots(figsize=(4, 4))

    def draw(t: int) -> None:
        ax.clear()
        _frame(ax, tpm[t], pos[: t + 1], heading[t], w, h)
        ax.set_title(f"t = {t}")

    FuncAnimation(fig, draw, frames=range(0, steps + 1, max(1, steps // 50))).save(
        path_gif, writer=PillowWriter(fps=10))
    plt.close(fig)


def _frame(ax, tpm: np.ndarray, pos_so_far: np.ndarray, heading: np.ndarray, w: int,
           h: int) -> Any:
    image = ax.imshow(tpm, origin="lower", extent=(0, w, 0, h), cmap="viridis")
    for u in range(pos_so_far.shape[1]):
        ax.plot(pos_so_far[:, u, 0], pos_so_far[:, u, 1], lw=1, color="white", alpha=0.8)
        x, y = pos_so_far[-1, u]
        ax.arrow(x, y, 2.5 * np.cos(heading[u]), 2.5 * np.sin(heading[u]), color="red",
                 width=0.3, length_includes_head=True)
    ax.set_xlim(0, w)
    ax.set_ylim(0, h)
    return image


def drift_scenario(path: Path, tpm: np.ndarray, start: np.ndarray, end: np.ndarray,
                   datum: np.ndarray, flights: dict[str, tuple[np.ndarray, float]],
                   title: str) -> None:
    """One drift scenario flown by several policies: the initial belief tpm[H, W] with the
    particles at the start and at the end (start, end [K, 2]), the forecast's datum track
    datum[T + 1, 2], and per policy (one panel each) the UAVs' paths pos[T + 1, N, 2] with
    the episode's found probability."""
    h, w = tpm.shape
    cols = min(4, len(flights))
    rows = -(-len(flights) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(3.6 * cols, 3.6 * rows), squeeze=False)
    for ax in axes.ravel()[len(flights):]:
        ax.axis("off")
    for ax, (name, (pos, found)) in zip(axes.ravel(), flights.items(), strict=False):
        ax.imshow(tpm, origin="lower", extent=(0, w, 0, h), cmap="Greys", alpha=0.9)
        ax.scatter(*start.T, s=2.0, color="tab:blue", alpha=0.35, lw=0)
        ax.scatter(*end.T, s=2.0, color="tab:orange", alpha=0.35, lw=0)
        ax.plot(*datum.T, ls="--", color="black", lw=1)
        for u in range(pos.shape[1]):
            ax.plot(pos[:, u, 0], pos[:, u, 1], lw=1.2, color=("tab:red", "tab:green",
                                                               "tab:purple", "tab:cyan")[u % 4])
        ax.set_xlim(0, w)
        ax.set_ylim(0, h)
        ax.set_title(f"{name}: found {found:.2f}", fontsize=9)
        ax.set_xticks([])
        ax.set_yticks([])
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
