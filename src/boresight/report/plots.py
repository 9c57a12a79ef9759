"""Scatter plots of horizontal errors with CEP and CE90 circles, as in the paper's Fig. 6."""

from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["scatter_panels"]


def scatter_panels(panels, path, title: str = "Horizontal error of the check points") -> None:
    """One scatter panel per (label, east/north errors (N, 2) in m, ErrorSummary); PNG written to *path*."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    k = len(panels)
    cols = min(3, k)
    rows = (k + cols - 1) // cols
    fig, axes = plt.subplots(rows, cols, figsize=(4.6 * cols, 4.4 * rows), squeeze=False)
    for ax, (label, en, summary) in zip(axes.ravel(), panels):
        en = np.asarray(en, dtype=float)
        good = np.all(np.isfinite(en), axis=1)
        ax.scatter(
            en[good, 0],
            en[good, 1],
            s=9,
            alpha=0.7,
            color="tab:blue",
            label=f"check points (n={good.sum()})",
        )
        t = np.linspace(0, 2 * np.pi, 200)
        for radius, style, name in ((summary.cep, "-", "CEP"), (summary.ce90, "--", "CE90")):
            if np.isfinite(radius):
                ax.plot(
                    radius * np.cos(t),
                    radius * np.sin(t),
                    style,
                    color="tab:red",
                    label=f"{name} {radius:.1f} m",
                )
        lim = 1.1 * max(
            np.nanmax(np.abs(en[good])) if good.any() else 1.0,
            summary.ce90 if np.isfinite(summary.ce90) else 1.0,
        )
        ax.set_xlim(-lim, lim)
        ax.set_ylim(-lim, lim)
        ax.set_aspect("equal")
        ax.axhline(0, color="0.8", lw=0.8)
        ax.axvline(0, color="0.8", lw=0.8)
        ax.set_title(f"{label}\nmean {summary.mean:.1f} m", fontsize=10)
        ax.set_xlabel("east error (m)")
        ax.set_ylabel("north error (m)")
        ax.legend(fontsize=7, loc="upper right")
    for ax in axes.ravel()[k:]:
        ax.axis("off")
    fig.suptitle(title)
    fig.tight_layout()
    from boresight.io.atomic import atomic_path

    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format=Path(path).suffix.lstrip(".").lower() or "png")
    plt.close(fig)
