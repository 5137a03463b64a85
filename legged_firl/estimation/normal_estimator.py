"""Terrain-normal estimation from what the robot senses: footholds or contact normals.

Batched over worlds with pure tensor ops (loops only over feet), no host synchronisation, so it
can run inside a captured GPU rollout.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from legged_firl.cost.terms import beta
from legged_firl.errors import ConfigError, InputError
from legged_firl.estimation.geometry import smallest_eigenpair_sym3, uphill_and_slope

FOOT_MODES = ("footholds", "contact_normal")
"""Allowed values of ``TerrainNormalEstimator(mode=...)``."""


@dataclass
class EstimatorOutput:
    """One update's estimate for every world."""

    normal: Tensor
    """[N, 3] unit terrain normal (up)."""
    uphill_dir: Tensor
    """[N, 3] unit uphill tangent direction, zero on flat ground."""
    slope_rad: Tensor
    """[N] slope angle."""
    beta: Tensor
    """[N] beta = max(0, sin slope) (eta = 1); scale by eta in the cost config, not here."""


class TerrainNormalEstimator:
    """Estimate the terrain normal under each robot from stance feet.

    ``mode="footholds"``: a recency-weighted total-least-squares plane through the last ``history``
    touchdown positions (world frame, from forward kinematics), refitted on each step with a new
    touchdown. A foothold is recorded when a foot touches down, not at every stance step:
    re-recording a standing foot would fill the buffer with copies of two or three points and make
    the plane degenerate. The fit is rejected, and the previous estimate held, when fewer than
    ``min_footholds`` are stored or when they are nearly collinear (second principal spread below
    ``min_spread_m``), e.g. feet in a line on a beam. Where the stored footholds lie farther than
    ``plane_tol_m`` (RMS) from their plane, they straddle a kink and only the newest ``recent`` are
    fitted (see :meth:`_fit_plane`): the estimate then follows a new slope within about one stride.
    ``mode="contact_normal"``: the mean of the simulator's contact normals of the feet in contact.
    Either way the estimate is held while airborne and smoothed by an exponential filter
    (``smoothing`` = weight of the previous estimate). After a reset a world's estimate is flat
    (0, 0, 1) until its first accepted measurement, which replaces it unfiltered.
    Limitation: a plane is one slope; on stairs it gives the mean incline of the recent footholds.
    """

    def __init__(
        self,
        num_envs: int,
        num_feet: int,
        device: torch.device | str,
        mode: str = "footholds",
        history: int = 8,
        smoothing: float = 0.5,
        min_footholds: int = 3,
        recency_decay: float = 0.85,
        min_spread_m: float = 0.03,
        recent: int = 4,
        plane_tol_m: float = 0.015,
    ) -> None:
        """Allocate per-world buffers. ``recency_decay`` weighs each older foothold by this factor per touchdown."""
        if mode not in FOOT_MODES:
            raise ConfigError(f"estimator.mode={mode!r} is not allowed; allowed: {', '.join(FOOT_MODES)}")
        if num_envs < 1 or num_feet < 1:
            raise ConfigError(f"estimator: num_envs={num_envs}, num_feet={num_feet}; both must be >= 1")
        if not 3 <= min_footholds <= history:
            raise ConfigError(
                f"estimator.min_footholds={min_footholds}, history={history}; need 3 <= min_footholds <= history"
            )
        if not 0.0 <= smoothing < 1.0:
            raise ConfigError(f"estimator.smoothing={smoothing!r} is not allowed; must be in [0, 1)")
        if not 0.0 < recency_decay <= 1.0:
            raise ConfigError(f"estimator.recency_decay={recency_decay!r} is not allowed; must be in (0, 1]")
        if not min_footholds <= recent <= history:
            raise ConfigError(
                f"estimator.recent={recent} is not allowed; need min_footholds={min_footholds} <= recent <= history={history}"
            )
        if not plane_tol_m > 0.0:
            raise ConfigError(f"estimator.plane_tol_m={plane_tol_m!r} is not allowed; must be > 0")
        if not min_spread_m > 0.0:
            raise ConfigError(f"estimator.min_spread_m={min_spread_m!r} is not allowed; must be > 0")
        self.num_envs, self.num_feet, self.device, self.mode = num_envs, num_feet, torch.device(device), mode
        self.history, self.smoothing, self.min_footholds = history, smoothing, min_footholds
        self.min_spread_m = min_spread_m
        self.recent, self.plane_tol_m = recent, plane_tol_m
        n, k = num_envs, history
        self._footholds = torch.zeros(n, k, 3, device=self.device)  # [N, K, 3] ring buffer (world frame)
        self._valid = torch.zeros(n, k, dtype=torch.bool, device=self.device)  # [N, K]
        self._next = torch.zeros(n, dtype=torch.long, device=self.device)  # [N] touchdowns written so far
        self._prev_contact = torch.zeros(n, num_feet, dtype=torch.bool, device=self.device)  # [N, F]
        self._has_estimate = torch.zeros(n, dtype=torch.bool, device=self.device)  # [N]
        self._normal = torch.zeros(n, 3, device=self.device)  # [N, 3]
        self._normal[:, 2] = 1.0
        # recency weight per age in touchdowns: newest 1, then decay, decay^2, ...
        self._decay_by_age = recency_decay ** torch.arange(k, device=self.device, dtype=torch.float32)  # [K]
        self._rows = torch.arange(n, device=self.device)  # [N]

    @property
    def normal(self) -> Tensor:
        """[N, 3] current estimate (a view; do not write)."""
        return self._normal

    _STATE = ("_footholds", "_valid", "_next", "_prev_contact", "_has_estimate", "_normal")

    def state_dict(self) -> dict[str, Tensor]:
        """Copies of the per-world buffers (footholds, contact history, current estimate)."""
        return {name.lstrip("_"): getattr(self, name).clone() for name in self._STATE}

    def load_state_dict(self, state: dict[str, Tensor]) -> None:
        """Restore a :meth:`state_dict`; ``InputError`` if a buffer's shape differs from this estimator's."""
        for name in self._STATE:
            mine, saved = getattr(self, name), state[name.lstrip("_")]
            if tuple(saved.shape) != tuple(mine.shape):
                raise InputError(
                    f"saved estimator buffer {name.lstrip('_')} has shape {tuple(saved.shape)}, expected {tuple(mine.shape)}"
                )
            setattr(self, name, saved.to(device=mine.device, dtype=mine.dtype).clone())

    def reset(self, env_mask: Tensor) -> None:
        """Forget the footholds of the worlds in ``env_mask`` [N] bool and set their estimate flat."""
        mask = env_mask.to(self.device, torch.bool)  # [N]
        # Out of place: buffers rebound inside rsl-rl's inference-mode rollout are inference
        # tensors, which cannot be updated in place outside it.
        self._valid = self._valid & ~mask[:, None]
        self._next = torch.where(mask, torch.zeros_like(self._next), self._next)
        self._prev_contact = self._prev_contact & ~mask[:, None]
        self._has_estimate = self._has_estimate & ~mask
        flat = torch.zeros_like(self._normal)
        flat[:, 2] = 1.0
        self._normal = torch.where(mask[:, None], flat, self._normal)

    def update(
        self, foot_pos_world: Tensor, in_contact: Tensor, contact_normal: Tensor | None = None
    ) -> EstimatorOutput:
        """Take one control step's foot positions [N, F, 3], contact flags [N, F] and (mode
        ``contact_normal``) contact normals [N, F, 3]; return the updated estimate."""
        self._check_shapes(foot_pos_world, in_contact, contact_normal)
        contact = in_contact.to(self.device, torch.bool)  # [N, F]
        if self.mode == "footholds":
            touched = self._record_touchdowns(foot_pos_world.to(self.device, self._footholds.dtype), contact)
            raw, ok, new_plane = self._fit_plane()
            # refit only on new footholds: the stored ones are already in the estimate, and
            # re-filtering them each step while airborne would let it drift
            ok = ok & touched
        elif contact_normal is None:  # unreachable: _check_shapes rejects it; kept for the type checker
            raise InputError("estimator.update: mode 'contact_normal' needs contact_normal")
        else:
            raw, ok = self._mean_contact_normal(contact_normal.to(self.device, self._normal.dtype), contact)
            new_plane = torch.zeros_like(ok)
        self._prev_contact = contact
        self._filter(raw, ok, new_plane)
        uphill, slope = uphill_and_slope(self._normal)
        return EstimatorOutput(normal=self._normal.clone(), uphill_dir=uphill, slope_rad=slope, beta=beta(slope, 1.0))

    def _check_shapes(self, pos: Tensor, contact: Tensor, normals: Tensor | None) -> None:
        n, f = self.num_envs, self.num_feet
        if tuple(pos.shape) != (n, f, 3) or tuple(contact.shape) != (n, f):
            raise InputError(
                f"estimator.update: foot_pos_world {tuple(pos.shape)} / in_contact {tuple(contact.shape)}; "
                f"expected ({n}, {f}, 3) / ({n}, {f})"
            )
        if self.mode == "contact_normal" and (normals is None or tuple(normals.shape) != (n, f, 3)):
            got = None if normals is None else tuple(normals.shape)
            raise InputError(f"estimator.update: mode 'contact_normal' needs contact_normal ({n}, {f}, 3), got {got}")

    def _record_touchdowns(self, pos: Tensor, contact: Tensor) -> Tensor:
        """Write each foot that just touched down into its world's ring buffer (loop over feet only);
        return which worlds had a touchdown [N] bool."""
        touchdown = contact & ~self._prev_contact  # [N, F]
        for foot in range(self.num_feet):
            td = touchdown[:, foot]  # [N]
            slot = self._next % self.history  # [N]
            old = self._footholds[self._rows, slot]  # [N, 3]
            self._footholds[self._rows, slot] = torch.where(td[:, None], pos[:, foot], old)
            self._valid[self._rows, slot] = self._valid[self._rows, slot] | td
            self._next = self._next + td.long()
        return touchdown.any(dim=1)

    def _fit_plane(self) -> tuple[Tensor, Tensor, Tensor]:
        """Plane normal [N, 3], whether it is trustworthy [N] bool and whether it is the recent fit
        of a new plane [N] bool.

        Two weighted total-least-squares fits: all stored footholds (recency-weighted) and the newest
        ``recent`` alone. The long fit is used where its RMS distance of the footholds from the plane
        is at most ``plane_tol_m``; where it is larger the footholds straddle a kink (the ramp's foot,
        a stair nosing) and the recent fit follows the new plane without waiting for the old
        footholds to age out.
        """
        k = self.history
        slots = torch.arange(k, device=self.device)  # [K]
        age = (self._next[:, None] - 1 - slots[None, :]) % k  # [N, K] touchdowns since each slot was written
        weight = self._decay_by_age[age] * self._valid  # [N, K]
        long_normal, long_evals = self._weighted_plane(weight)
        short_normal, short_evals = self._weighted_plane(weight * (age < self.recent))
        straddles = long_evals[:, 0] > self.plane_tol_m**2  # [N] mean squared residual of the long fit
        normal = torch.where(straddles[:, None], short_normal, long_normal)
        evals = torch.where(straddles[:, None], short_evals, long_evals)
        enough = self._valid.sum(dim=1) >= self.min_footholds  # [N]
        spread_ok = evals[:, 1] >= self.min_spread_m**2  # [N]
        return normal, enough & spread_ok, straddles

    def _weighted_plane(self, weight: Tensor) -> tuple[Tensor, Tensor]:
        """Up-oriented least-spread direction [N, 3] and ascending eigenvalues [N, 3] of the
        ``weight`` [N, K]-weighted foothold covariance."""
        total = weight.sum(dim=1).clamp(min=1e-12)  # [N]
        centroid = (weight[..., None] * self._footholds).sum(dim=1) / total[:, None]  # [N, 3]
        offsets = self._footholds - centroid[:, None, :]  # [N, K, 3]
        cov = torch.einsum("nk,nki,nkj->nij", weight, offsets, offsets) / total[:, None, None]  # [N, 3, 3]
        # eigh instead of solving z = ax + by + c: no preferred axis, and the middle eigenvalue says
        # directly how far the footholds are from collinear
        if self.device.type == "cuda":
            evals, normal = smallest_eigenpair_sym3(cov)  # eigh would synchronise with the host every step
        else:
            evals, evecs = torch.linalg.eigh(cov)  # [N, 3] ascending, [N, 3, 3] columns
            normal = evecs[..., 0]  # [N, 3] direction of least spread
        return torch.where(normal[:, 2:3] < 0.0, -normal, normal), evals

    def _mean_contact_normal(self, normals: Tensor, contact: Tensor) -> tuple[Tensor, Tensor]:
        """Mean up-oriented contact normal of the feet in contact [N, 3] and whether any foot is [N] bool."""
        oriented = torch.where(normals[..., 2:3] < 0.0, -normals, normals)  # [N, F, 3]
        summed = (oriented * contact[..., None]).sum(dim=1)  # [N, 3]
        norm = torch.linalg.vector_norm(summed, dim=-1)  # [N]
        ok = contact.any(dim=1) & (norm > 1e-6)
        return summed / norm.clamp(min=1e-6)[:, None], ok

    def _filter(self, raw: Tensor, ok: Tensor, new_plane: Tensor) -> None:
        """Exponential filter on accepted measurements; hold elsewhere. The first one after a reset
        and one of a new plane (``new_plane`` [N] bool: the footholds straddle a kink) replace the
        estimate: the old plane is no prior for the new one."""
        blended = self.smoothing * self._normal + (1.0 - self.smoothing) * raw  # [N, 3]
        blended = blended / torch.linalg.vector_norm(blended, dim=-1, keepdim=True).clamp(min=1e-9)
        fresh = torch.where((self._has_estimate & ~new_plane)[:, None], blended, raw)
        self._normal = torch.where(ok[:, None], fresh, self._normal)
        self._has_estimate = self._has_estimate | ok
