"""Write a terrain grid out for looking at: a mesh file and a PNG heightmap with starts and goals."""

from __future__ import annotations

import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # headless: the CLI runs on machines without a display
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Circle  # noqa: E402

from legged_firl.terrain.grid import TerrainGrid  # noqa: E402
from legged_firl.terrain.ground_truth import support_width_map  # noqa: E402

MESH_FORMATS = ("obj", "ply", "stl", "glb")


def write_mesh(grid: TerrainGrid, path: Path) -> Path:
    """Export all tiles plus the flat border as one mesh; the format follows the suffix."""
    grid.mesh().export(str(path))
    return path


def write_heightmap_png(grid: TerrainGrid, path: Path) -> Path:
    """Two panels: heights with starts (arrows along the start yaw) and goal discs, and support width.

    Tile borders are dashed; each row is labelled with its difficulty value.
    """
    ny, nx = grid.heights_m.shape
    x0, y0 = grid.origin_xy
    extent = (x0, x0 + (nx - 1) * grid.resolution_m, y0, y0 + (ny - 1) * grid.resolution_m)
    support = support_width_map(grid.heights_m, grid.resolution_m)  # [ny, nx]
    aspect = (extent[3] - extent[2]) / max(extent[1] - extent[0], 1e-9)
    fig, axes = plt.subplots(1, 2, figsize=(13, max(4.0, 6.0 * aspect)), constrained_layout=True)
    panels = (
        (axes[0], grid.heights_m, "terrain", "height (m)"),
        (axes[1], support, "viridis", "support width: distance to a drop edge (m)"),
    )
    sx, sy = grid.tile_size_m
    for ax, data, cmap, label in panels:
        im = ax.imshow(data, origin="lower", extent=extent, cmap=cmap, interpolation="nearest")
        fig.colorbar(im, ax=ax, label=label, shrink=0.8)
        for c in range(grid.num_cols + 1):
            ax.axvline(c * sx, color="k", lw=0.6, ls="--")
        for r in range(grid.num_rows + 1):
            ax.axhline(r * sy, color="k", lw=0.6, ls="--")
        starts = grid.starts.reshape(-1, 4)
        arrow = 0.6 * min(sx, sy) / 8.0
        for x, y, _, yaw in starts:
            ax.annotate(
                "",
                xy=(x + arrow * math.cos(yaw), y + arrow * math.sin(yaw)),
                xytext=(x, y),
                arrowprops={"arrowstyle": "-|>", "color": "tab:orange", "lw": 2.0},
            )
        ax.plot(starts[:, 0], starts[:, 1], "o", color="tab:orange", mec="k", ms=6, label="start (arrow: yaw)")
        for x, y, _ in grid.goals.reshape(-1, 3):
            ax.add_patch(Circle((x, y), grid.goal_radius_m, fill=False, ec="red", lw=1.5))
        ax.plot([], [], "o", mfc="none", mec="red", label="goal disc")
        ax.set_yticks([(r + 0.5) * sy for r in range(grid.num_rows)])
        ax.set_yticklabels([f"{v:g}" for v in grid.difficulty])
        ax.set_ylabel(f"row difficulty: {grid.difficulty_name}")
        ax.set_xlabel("x (m)")
        ax.legend(loc="lower right", fontsize=7)
    axes[0].set_title(
        f"{grid.recipe}: {grid.num_rows} rows x {grid.num_cols} cols, {grid.resolution_m * 100:g} cm cells"
    )
    axes[1].set_title("support width (clamped)")
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def export_grid(grid: TerrainGrid, out_dir: Path, mesh_format: str = "obj") -> list[Path]:
    """Write ``terrain.<mesh_format>``, ``heightmap.png`` and ``heights.npy`` into ``out_dir``."""
    out_dir.mkdir(parents=True, exist_ok=True)
    np.save(out_dir / "heights.npy", grid.heights_m)
    return [
        write_mesh(grid, out_dir / f"terrain.{mesh_format}"),
        write_heightmap_png(grid, out_dir / "heightmap.png"),
        out_dir / "heights.npy",
    ]
