"""One exploration rule for every algorithm: an optional ceiling and floor on the policy's action std.

With a state-independent (scalar) std and a fixed entropy bonus, an actor whose advantages carry
little signal lets the bonus dominate and the std grows: on ramp_climb the CVaR actors' std ran from
0.5 to 0.72–0.80 while PPO's fell to 0.27 (docs/method.md, "Exploration"). ``algo.max_std`` projects
the std back to at most that value after every update (``max_std = init_std`` is "never above the
initial std"); None, the default, leaves rsl-rl's behaviour unchanged. The projection is applied to
the parameter after the optimiser's steps, not as a clamp inside the distribution: rsl-rl's
``std_range`` clamps in the forward pass, whose zero gradient above the bound would freeze a std
that crossed it.

``algo.min_std`` is the other side: without an entropy bonus (the quadruped tasks' rule) PPO's std
falls from 0.5 to 0.10-0.12 within 530 iterations at 8192 worlds, and on the stairs and the beam the
curriculum then stops at the first row that asks for a new skill (docs/benchmarks.md). A floor keeps
some exploration there without the bonus that let the CVaR actors' std run away. None, the default:
no floor.
"""

from __future__ import annotations

import math

import torch

from legged_firl.errors import ConfigError


class StdBoundsMixin:
    """Algorithm mixin: after each ``update()`` the actor's std is projected to ``[min_std, max_std]``.

    Put it before rsl-rl's PPO in the bases; it takes the keywords ``max_std`` and ``min_std`` (None:
    off) out of the algorithm's arguments. Works with rsl-rl's Gaussian distribution (``std_type``
    scalar or log).
    """

    max_std: float | None
    """Ceiling of the action std, or None (no ceiling)."""
    min_std: float | None
    """Floor of the action std, or None (no floor)."""

    def __init__(
        self, *args: object, max_std: float | None = None, min_std: float | None = None, **kwargs: object
    ) -> None:
        """Build the algorithm, then check that its actor has a std parameter to project (the bounds' values are
        checked with the other settings, :meth:`legged_firl.rl.presets.PPOSettings.validate`)."""
        super().__init__(*args, **kwargs)  # type: ignore[call-arg]
        self.max_std = None if max_std is None else float(max_std)
        self.min_std = None if min_std is None else float(min_std)
        for name in ("max_std", "min_std"):
            if getattr(self, name) is not None and self._std_parameter() is None:
                raise ConfigError(
                    f"algo.{name} needs an actor with rsl-rl's GaussianDistribution (a learnt std parameter)"
                )

    def _std_parameter(self) -> tuple[torch.Tensor, bool] | None:
        """The actor's std parameter and whether it is stored as log std; None if it has none."""
        distribution = getattr(self.get_policy(), "distribution", None)  # type: ignore[attr-defined]
        if isinstance(getattr(distribution, "std_param", None), torch.Tensor):
            return distribution.std_param, False  # type: ignore[union-attr]
        if isinstance(getattr(distribution, "log_std_param", None), torch.Tensor):
            return distribution.log_std_param, True  # type: ignore[union-attr]
        return None

    def update(self) -> dict[str, float]:
        """The base algorithm's update, then the projection of the std onto ``[min_std, max_std]``."""
        loss_dict = super().update()  # type: ignore[misc]
        found = self._std_parameter() if (self.max_std, self.min_std) != (None, None) else None
        if found is not None:
            parameter, is_log = found
            low, high = (None if v is None else (math.log(v) if is_log else v) for v in (self.min_std, self.max_std))
            with torch.no_grad():
                parameter.clamp_(min=low, max=high)  # type: ignore[arg-type]
        return loss_dict
