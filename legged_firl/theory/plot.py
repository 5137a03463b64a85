"""Level sets of the CVaR value functions on the slope grid (matplotlib, Agg backend)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402  (after choosing the headless backend)
import numpy as np  # noqa: E402


def plot_value_levels(grids: dict[str, np.ndarray], titles: dict[str, str], path: Path, suptitle: str) -> None:
    """One panel per value grid [rows, cols] (row = uphill), filled levels plus contour lines; goal marked."""
    fig, axes = plt.subplots(1, len(grids), figsize=(4.2 * len(grids), 4.0), constrained_layout=True)
    for ax, (key, values) in zip(np.atleast_1d(axes), grids.items()):
        rows, cols = values.shape
        im = ax.imshow(values, origin="lower", cmap="viridis", interpolation="nearest")
        ax.contour(values, levels=12, colors="white", linewidths=0.7)
        goal_r, goal_c = np.unravel_index(np.argmin(values), values.shape)
        ax.plot(goal_c, goal_r, marker="*", color="red", markersize=14, label="goal")
        ax.set_title(titles[key], fontsize=10)
        ax.set_xlabel("lateral cell")
        ax.set_ylabel("uphill cell")
        ax.set_xticks(range(cols))
        ax.set_yticks(range(rows))
        fig.colorbar(im, ax=ax, shrink=0.8, label="CVaR cost-to-go")
    fig.suptitle(suptitle)
    fig.savefig(path, dpi=110)
    plt.close(fig)
