"""Rasterise a terrain mesh to heights by casting vertical rays down onto it.

This is trimesh's ``ray_triangle`` algorithm (rtree broad phase, plane/barycentric narrow phase)
with its two per-ray Python loops replaced by bulk operations: one ``rtree`` bulk query
(``Index.intersection_v``) for the candidates and ``np.maximum.at`` for the first hit (for rays
pointing straight down the first hit is the highest one). Results equal
``trimesh.ray.ray_triangle.RayMeshIntersector.intersects_location(..., multiple_hits=False)``
(the tests check this) at 3-10x the speed. Downward-facing faces are skipped: for a closed
solid (or an open surface wound with its normals up) the highest hit is always on an upward face.

Vertical faces are parallel to the rays and never hit, so risers and cliffs stay sharp: a sample
is either on the tread above or on the one below.
"""

from __future__ import annotations

import numpy as np
import trimesh
from trimesh import intersections
from trimesh import triangles as triangles_mod
from trimesh.constants import tol


def cast_heights(mesh: trimesh.Trimesh, xy: np.ndarray, miss_height_m: float = 0.0) -> np.ndarray:
    """Height of the highest surface of ``mesh`` above each point of ``xy`` [N, 2] -> [N] float64.

    Points that no ray hits (outside the mesh's footprint) get ``miss_height_m``.
    """
    xy = np.asarray(xy, dtype=np.float64)
    n = len(xy)
    heights = np.full(n, -np.inf)  # [N]
    if n == 0:
        return heights
    z_lo, z_hi = float(mesh.bounds[0, 2]) - 1.0, float(mesh.bounds[1, 2]) + 1.0
    # only faces seen from above can be the highest hit of a solid: skipping the others halves the
    # candidates (an open surface must therefore be wound with its normals up)
    up = np.nonzero(mesh.face_normals[:, 2] > tol.zero)[0]  # [U]
    triangles = mesh.triangles[up]  # [U, 3, 3]
    normals = mesh.face_normals[up]  # [U, 3]
    tree = triangles_mod.bounds_tree(triangles)  # rtree of triangle AABBs
    mins = np.column_stack([xy, np.full(n, z_lo)])  # [N, 3] the vertical ray's AABB
    maxs = np.column_stack([xy, np.full(n, z_hi)])  # [N, 3]
    cand_tri, counts = tree.intersection_v(mins, maxs)
    cand_tri = np.asarray(cand_tri, dtype=np.int64)  # [C]
    cand_ray = np.repeat(np.arange(n), np.asarray(counts, dtype=np.int64))  # [C]
    if len(cand_tri):
        tris = triangles[cand_tri]  # [C, 3, 3]
        origins = np.column_stack([xy[cand_ray], np.full(len(cand_ray), z_hi)])  # [C, 3]
        down = np.broadcast_to(np.array([0.0, 0.0, -1.0]), origins.shape)  # [C, 3]
        location, valid = intersections.planes_lines(
            plane_origins=tris[:, 0, :], plane_normals=normals[cand_tri], line_origins=origins, line_directions=down
        )  # location [V, 3] for the V valid (non-parallel) candidates
        if valid.any():
            bary = triangles_mod.points_to_barycentric(tris[valid], location)  # [V, 3]
            inside = ((bary > -tol.zero) & (bary < 1 + tol.zero)).all(axis=1)  # same test as trimesh
            np.maximum.at(heights, cand_ray[valid][inside], location[inside, 2])
    heights[~np.isfinite(heights)] = miss_height_m
    return heights
