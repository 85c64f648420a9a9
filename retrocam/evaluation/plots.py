"""Plots in the paper's style: detection probability over distance, RGB green, IR black, fused red."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

COLORS = {"rgb": "#2ca02c", "ir": "#000000", "fused": "#d62728"}
LABELS = {"rgb": "RGB", "ir": "IR", "fused": "RGB + IR"}


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib import pyplot as plt

    return plt


def _curve(ax: Any, doc: dict[str, Any], streams: Sequence[str] = ("rgb", "ir", "fused")) -> None:
    xs = [(b["lo"] + b["hi"]) / 2 for b in doc["bins"]]
    for s in streams:
        ax.plot(
            xs,
            [b[s]["p"] for b in doc["bins"]],
            color=COLORS[s],
            label=LABELS[s],
            lw=1.6 if s != "fused" else 1.2,
            marker="o",
            ms=2.5,
        )
    ax.set_ylim(-0.03, 1.03)
    ax.set_xlim(0, doc["max_m"])
    ax.grid(alpha=0.3)


def plot_probability(doc: dict[str, Any], path: Path, title: str = "") -> Path:
    """One figure: p over distance for the three streams."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(5.0, 3.2))
    _curve(ax, doc)
    ax.set_xlabel("distance (m)")
    ax.set_ylabel("detection probability")
    if title:
        ax.set_title(title, fontsize=10)
    ax.legend(loc="lower left", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def plot_grid(
    cells: dict[tuple[str, str], dict[str, Any]],
    rows: Sequence[str],
    cols: Sequence[str],
    path: Path,
    title: str,
) -> Path:
    """A grid of small plots (rows x columns), like the paper's result tables."""
    plt = _pyplot()
    fig, axes = plt.subplots(
        len(rows),
        len(cols),
        figsize=(3.0 * len(cols), 2.3 * len(rows)),
        squeeze=False,
        sharex=True,
        sharey=True,
    )
    for i, r in enumerate(rows):
        for j, c in enumerate(cols):
            ax = axes[i][j]
            if (r, c) in cells:
                _curve(ax, cells[(r, c)])
            if i == 0:
                ax.set_title(c, fontsize=9)
            if j == 0:
                ax.set_ylabel(f"{r}\np", fontsize=9)
            if i == len(rows) - 1:
                ax.set_xlabel("distance (m)", fontsize=9)
    axes[0][0].legend(loc="lower left", fontsize=7)
    fig.suptitle(title, fontsize=11)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_tilts(
    docs: dict[str, dict[str, Any]], path: Path, title: str, stream: str = "fused"
) -> Path:
    """``stream``'s probability over distance, one line per tilt (like the paper's Figure 3)."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(5.0, 3.2))
    shades = ["#fcae91", "#fb6a4a", "#a50f15", "#67000d"]
    for k, (label, doc) in enumerate(docs.items()):
        xs = [(b["lo"] + b["hi"]) / 2 for b in doc["bins"]]
        ax.plot(
            xs,
            [b[stream]["p"] for b in doc["bins"]],
            color=shades[k % len(shades)],
            label=label,
            marker="o",
            ms=2.5,
        )
        ax.set_xlim(0, doc["max_m"])
    ax.set_ylim(-0.03, 1.03)
    ax.grid(alpha=0.3)
    ax.set_xlabel("distance (m)")
    ax.set_ylabel(f"detection probability ({LABELS[stream]})")
    ax.set_title(title, fontsize=10)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def plot_fusion_ratio(
    rows: Sequence[tuple[str, float | None, int]], path: Path, title: str
) -> Path:
    """Fused translation RMS / the better single stream's, one bar per configuration.

    ``rows`` holds ``(configuration, ratio or None, n frames)``; configurations
    without frames where both streams detected show no bar.
    """
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6.4, 0.32 * len(rows) + 1.2))
    ys = list(range(len(rows)))[::-1]
    ratios = [r if r is not None else 0.0 for _, r, _ in rows]
    ax.barh(ys, ratios, color=COLORS["fused"], height=0.6)
    for y, (_, r, n) in zip(ys, rows, strict=True):
        ax.text(
            (r or 0.0) + 0.02,
            y,
            f"{r:.2f} (n={n})" if r is not None else "n=0",
            va="center",
            fontsize=7,
        )
    ax.axvline(1.0, color="#000000", lw=1.0)
    ax.set_yticks(ys)
    ax.set_yticklabels([label for label, _, _ in rows], fontsize=7)
    ax.set_xlim(0, max([1.4, *(r + 0.4 for r in ratios)]))
    ax.set_xlabel("fused RMS / better stream's RMS (frames where both detect)", fontsize=9)
    ax.set_title(title, fontsize=10)
    ax.grid(alpha=0.3, axis="x")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
