"""Terrain: trimesh sub-terrain builders rasterised to heightfields, a difficulty grid, ground truth.

``build_terrain(TerrainConfig(recipe="ramp", num_rows=5, num_cols=4))`` gives a ``TerrainGrid``
(heights for a MuJoCo hfield, starts, goals, per-tile meshes); ``GroundTruth(grid, device)``
answers height, normal, slope, uphill direction and support width at world (x, y) in torch.
``python -m legged_firl.terrain --recipe ramp --out DIR`` exports a mesh and a PNG to look at.
"""

from legged_firl.terrain.config import RECIPES, TerrainConfig, terrain_config
from legged_firl.terrain.grid import TerrainGrid, build_terrain
from legged_firl.terrain.ground_truth import GroundTruth

__all__ = ["RECIPES", "GroundTruth", "TerrainConfig", "TerrainGrid", "build_terrain", "terrain_config"]
