"""Base and thigh ground contact for the fall rule: from touch sensors, or from geometry where they do not collide.

With every collision geom colliding (``physics.terrain_contacts = "all"``, the default) the base and thigh
touch sensors say it (:class:`SensedContact`).

With ``physics.terrain_contacts = "feet_shanks"`` only the feet and shanks collide with the heightfield
(the contact diet: a box against a heightfield is the most expensive collision pair there is). The base
and thighs touch the ground only when the robot falls, and the fall rule ends the episode at that
touch, so their contact forces never act for longer than one control interval. What the fall rule
needs from them is whether they touch, and that is read here from the terrain's ground truth: a grid
of points on each box's surface (no two more than ``spacing_m`` apart along an edge), and the box
touches where any of them is at or below the terrain's height under it.
"""

from __future__ import annotations

import itertools
import math

import torch

from legged_firl.robots import BASE_GEOM, THIGH_GEOM_FMT
from legged_firl.sim import BASE_SENSOR, THIGH_SENSOR_FMT, SimWorld
from legged_firl.terrain.ground_truth import GroundTruth

SPACING_M = 0.1
"""Largest gap between neighbouring sample points along a box edge."""


def box_surface_points(half_size: tuple[float, float, float], spacing_m: float = SPACING_M) -> torch.Tensor:
    """[P, 3] points on the surface of a box of ``half_size`` in its own frame: a grid, interior removed."""
    axes = []
    for h in half_size:
        count = max(2, math.ceil(2 * h / spacing_m) + 1)
        axes.append(torch.linspace(-h, h, count))
    points = []
    for i, j, k in itertools.product(*(range(len(a)) for a in axes)):
        on_face = i in (0, len(axes[0]) - 1) or j in (0, len(axes[1]) - 1) or k in (0, len(axes[2]) - 1)
        if on_face:
            points.append((axes[0][i], axes[1][j], axes[2][k]))
    return torch.tensor(points, dtype=torch.float32)


class SensedContact:
    """Base and thigh contact from the model's touch sensors against the terrain geom."""

    def __init__(self, sim: SimWorld, legs: tuple[str, ...] | list[str], device: str) -> None:
        self._base_col = sim.sensor_slice(BASE_SENSOR).start
        self._thigh_cols = torch.tensor(
            [sim.sensor_slice(THIGH_SENSOR_FMT.format(leg=leg)).start for leg in legs], device=device
        )

    def read(self, sim: SimWorld, ground: GroundTruth) -> tuple[torch.Tensor, torch.Tensor]:
        """([N] base touches, [N] any thigh touches) after the last physics substep."""
        data = sim.sensordata
        return data[:, self._base_col] > 0.5, (data[:, self._thigh_cols] > 0.5).any(-1)


class BodyContact:
    """Which of a set of box geoms are at or below the terrain, per world."""

    def __init__(self, geom_ids: list[int], half_sizes: list[tuple[float, float, float]], device: str) -> None:
        self.num_boxes = len(geom_ids)
        # boxes of one size share one grid of points and one batched rotation (ANYmal: the base, then four thighs)
        self.groups: list[tuple[torch.Tensor, torch.Tensor]] = []  # ([k] geom ids, [P, 3] points in the box frame)
        grouped: list[int] = []  # box indices in the order the groups compute them
        for size in dict.fromkeys(half_sizes):
            boxes = [i for i, h in enumerate(half_sizes) if h == size]
            grouped += boxes
            self.groups.append(
                (torch.tensor([geom_ids[i] for i in boxes], device=device), box_surface_points(size).to(device))
            )
        self.order = torch.tensor(grouped, device=device).argsort()  # back to the callers' box order

    def touching(self, geom_xpos: torch.Tensor, geom_xmat: torch.Tensor, ground: GroundTruth) -> torch.Tensor:
        """[N, G] bool: box g of world n has a surface point at or below the terrain.

        ``geom_xpos`` [N, ngeom, 3] and ``geom_xmat`` [N, ngeom, 3, 3] are MuJoCo's (geom frame to world).
        One rotation per box and world, applied to all of that box's points at once.
        """
        per_group = []
        for ids, points in self.groups:
            pos = geom_xpos[:, ids]  # [N, k, 3]
            world = pos[:, :, None] + torch.einsum("nkij,pj->nkpi", geom_xmat[:, ids], points)  # [N, k, P, 3]
            ground_z = ground.height(world[..., :2].reshape(-1, 2)).reshape(world.shape[:3])  # [N, k, P]
            per_group.append((world[..., 2] <= ground_z).any(-1))  # [N, k]
        return torch.cat(per_group, dim=1)[:, self.order]

    def read(self, sim: SimWorld, ground: GroundTruth) -> tuple[torch.Tensor, torch.Tensor]:
        """([N] base touches, [N] any thigh touches): the first box is the base, the others the thighs."""
        touching = self.touching(sim.geom_xpos, sim.geom_xmat, ground)
        return touching[:, 0], touching[:, 1:].any(-1)


def body_contact_for(
    model, legs: tuple[str, ...] | list[str], sim: SimWorld, terrain_contacts: str, device: str
) -> SensedContact | BodyContact:
    """The reader ``physics.terrain_contacts`` asks for: sensors for ``"all"``, geometry for ``"feet_shanks"``."""
    if terrain_contacts == "all":
        return SensedContact(sim, legs, device)
    names = [BASE_GEOM, *(THIGH_GEOM_FMT.format(leg=leg) for leg in legs)]
    ids = [int(model.geom(name).id) for name in names]
    sizes = [(float(model.geom_size[i][0]), float(model.geom_size[i][1]), float(model.geom_size[i][2])) for i in ids]
    return BodyContact(ids, sizes, device)
