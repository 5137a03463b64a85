"""rsl-rl PPO with ``update()`` split into named steps that subclasses override one at a time.

rsl-rl's ``PPO.update`` is one 160-line method with no hook for the value loss. This subclass keeps
everything else of rsl-rl's PPO (``act``, ``process_env_step`` with its time-out bootstrap,
``compute_returns``, storage, save/load, multi-GPU ``reduce_parameters``) and re-expresses the update
as: mini-batches → actor loss → critic loss → optimizer step. With the default hooks it is PPO's
update (clipped surrogate, optionally clipped squared value loss, entropy bonus, rsl-rl's adaptive
learning rate) plus an optional KL(π_old‖π) penalty whose coefficient is annealed linearly to 0
over ``kl_anneal_fraction`` of the planned run (:class:`~legged_firl.rl.runner.FirlRunner` tells
the algorithm the run's length; under a bare rsl-rl runner nobody does and β_KL stays at its start).
Not supported (``ConfigError``): recurrent models, RND, symmetry augmentation.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator

import torch
import torch.nn as nn
from rsl_rl.algorithms import PPO
from rsl_rl.models import MLPModel
from rsl_rl.storage import RolloutStorage
from tensordict import TensorDict

from legged_firl.errors import ConfigError
from legged_firl.rl.losses import clipped_surrogate, clipped_value_loss, kl_coef, normalize_advantages


@dataclasses.dataclass
class LossTerms:
    """One loss step's result: the differentiable total and the named terms to log."""

    total: torch.Tensor
    """Scalar to minimise."""

    logs: dict[str, torch.Tensor]
    """Detached-or-not scalar terms, averaged over mini-batches and logged as ``Loss/<name>``."""


def record_extra(buffer: torch.Tensor, step: int, extras: dict[str, torch.Tensor], key: str, default: float) -> None:
    """Write ``extras[key]`` ``[N]`` into row ``step`` of a rollout buffer ``[T, N, 1]`` (``default`` if absent).

    In place and without a host sync, so it can run inside the rollout's inference mode.
    """
    value = extras.get(key)
    if value is None:
        buffer[step] = default
    else:
        buffer[step] = value.reshape(-1, 1).to(buffer)


class StepwisePPO(PPO):
    """PPO whose update is ``_mini_batches`` → ``_actor_loss`` → ``_critic_loss`` → ``_optimizer_step``."""

    kl_coef_start: float
    """Initial coefficient β_KL of the KL(π_old‖π) penalty (0 disables it)."""

    kl_anneal_fraction: float
    """Fraction of the planned run (in env steps, all envs and ranks) over which β_KL decays to 0."""

    planned_env_steps: float | None
    """Env steps of the whole planned run (set by :meth:`plan_iterations`); None: not told."""

    env_steps: int
    """Env steps collected before the current rollout (iterations × envs × steps per env × ranks)."""

    def __init__(
        self,
        actor: MLPModel,
        critic: MLPModel,
        storage: RolloutStorage,
        kl_coef_start: float = 0.0,
        kl_anneal_fraction: float = 0.1,
        **ppo_kwargs: object,
    ) -> None:
        """Build rsl-rl's PPO from ``ppo_kwargs`` and add the KL-penalty schedule."""
        if ppo_kwargs.get("rnd_cfg") or ppo_kwargs.get("symmetry_cfg"):
            raise ConfigError("rnd_cfg and symmetry_cfg are not supported by legged_firl's stepwise algorithms")
        if actor.is_recurrent or critic.is_recurrent:
            raise ConfigError("recurrent actor/critic models are not supported by legged_firl's stepwise algorithms")
        if kl_coef_start < 0.0:
            raise ConfigError(f"algo.kl_coef_start={kl_coef_start} is not allowed; must be >= 0")
        if not 0.0 < kl_anneal_fraction <= 1.0:
            raise ConfigError(f"algo.kl_anneal_fraction={kl_anneal_fraction} is not allowed; must be in (0, 1]")
        super().__init__(actor, critic, storage, **ppo_kwargs)  # type: ignore[arg-type]
        self.kl_coef_start = float(kl_coef_start)
        self.kl_anneal_fraction = float(kl_anneal_fraction)
        self.planned_env_steps = None
        self.env_steps = 0

    def plan_iterations(self, total_iterations: int) -> None:
        """Tell the KL schedule the run's length: iterations from 0 (a resumed run counts its past)."""
        st = self.storage
        self.planned_env_steps = float(
            total_iterations * st.num_envs * st.num_transitions_per_env * self.gpu_world_size
        )

    def current_kl_coef(self) -> float:
        """β_KL for the coming update, from the env steps collected before this iteration's rollout."""
        if self.planned_env_steps is None:
            return self.kl_coef_start
        return kl_coef(self.env_steps, self.kl_coef_start, self.kl_anneal_fraction * self.planned_env_steps)

    # ---- step 1: mini-batches -------------------------------------------------------------------

    def _rollout_extras(self) -> dict[str, torch.Tensor]:
        """Extra per-transition tensors ``[T, N, ...]`` to slice into mini-batches (none by default)."""
        return {}

    def _mini_batches(self) -> Iterator[tuple[RolloutStorage.Batch, dict[str, torch.Tensor]]]:
        """Shuffled flat mini-batches of the rollout, with the matching rows of :meth:`_rollout_extras`."""
        st = self.storage
        batch_size = st.num_envs * st.num_transitions_per_env
        mini_batch_size = batch_size // self.num_mini_batches
        observations = st.observations.flatten(0, 1)
        actions = st.actions.flatten(0, 1)
        values = st.values.flatten(0, 1)
        returns = st.returns.flatten(0, 1)
        old_log_prob = st.actions_log_prob.flatten(0, 1)
        advantages = st.advantages.flatten(0, 1)
        old_params = tuple(p.flatten(0, 1) for p in st.distribution_params)  # type: ignore[union-attr]
        extras = {name: tensor.flatten(0, 1) for name, tensor in self._rollout_extras().items()}
        for _ in range(self.num_learning_epochs):
            order = torch.randperm(self.num_mini_batches * mini_batch_size, device=self.device)
            for first in range(0, self.num_mini_batches * mini_batch_size, mini_batch_size):
                rows = order[first : first + mini_batch_size]
                batch = RolloutStorage.Batch(
                    observations=observations[rows],  # type: ignore[arg-type]
                    actions=actions[rows],
                    values=values[rows],
                    advantages=advantages[rows],
                    returns=returns[rows],
                    old_actions_log_prob=old_log_prob[rows],
                    old_distribution_params=tuple(p[rows] for p in old_params),
                )
                yield batch, {name: tensor[rows] for name, tensor in extras.items()}

    # ---- step 2: actor loss ---------------------------------------------------------------------

    def _actor_loss(self, batch: RolloutStorage.Batch, kl_penalty_coef: float | torch.Tensor) -> LossTerms:
        """Clipped surrogate + β_KL·KL(π_old‖π) − entropy bonus; also drives the adaptive learning rate."""
        advantages = batch.advantages
        if self.normalize_advantage_per_mini_batch:
            advantages = normalize_advantages(advantages)  # type: ignore[arg-type]
        self._policy_forward(batch.observations)  # type: ignore[arg-type]
        log_prob = self.actor.get_output_log_prob(batch.actions)  # type: ignore[arg-type]
        entropy = self.actor.output_entropy.mean()
        kl = self.actor.get_kl_divergence(batch.old_distribution_params, self.actor.output_distribution_params).mean()  # type: ignore[arg-type]
        if self.desired_kl is not None and self.schedule == "adaptive":
            self._adapt_learning_rate(kl.detach())
        surrogate = clipped_surrogate(log_prob, batch.old_actions_log_prob, advantages, self.clip_param)  # type: ignore[arg-type]
        total = surrogate + kl_penalty_coef * kl - self.entropy_coef * entropy
        return LossTerms(total, {"surrogate": surrogate, "kl": kl, "entropy": entropy})

    def _policy_forward(self, observations: TensorDict) -> None:
        """The actor's forward that sets its distribution for the batch (rsl-rl's, which also samples)."""
        self.actor(observations, stochastic_output=True)

    def _adapt_learning_rate(self, kl_mean: torch.Tensor) -> None:
        """rsl-rl's adaptive schedule: shrink the rate 1.5× above 2·desired KL, grow it below half."""
        if self.is_multi_gpu:
            torch.distributed.all_reduce(kl_mean, op=torch.distributed.ReduceOp.SUM)
            kl_mean /= self.gpu_world_size
        if self.gpu_global_rank == 0:
            if kl_mean > self.desired_kl * 2.0:
                self.learning_rate = max(1e-5, self.learning_rate / 1.5)
            elif self.desired_kl / 2.0 > kl_mean > 0.0:
                self.learning_rate = min(1e-2, self.learning_rate * 1.5)
        if self.is_multi_gpu:
            rate = torch.tensor(self.learning_rate, device=self.device)
            torch.distributed.broadcast(rate, src=0)
            self.learning_rate = rate.item()
        for group in self.optimizer.param_groups:
            group["lr"] = self.learning_rate

    # ---- step 3: critic loss --------------------------------------------------------------------

    def _critic_loss(self, batch: RolloutStorage.Batch, extra: dict[str, torch.Tensor]) -> LossTerms:
        """rsl-rl's squared value loss against the stored returns (clipped if configured)."""
        values = self.critic(batch.observations)
        loss = clipped_value_loss(values, batch.values, batch.returns, self.clip_param, self.use_clipped_value_loss)  # type: ignore[arg-type]
        return LossTerms(loss, {"value": loss})

    # ---- step 4: optimizer step -----------------------------------------------------------------

    def _optimizer_step(self, loss: torch.Tensor) -> None:
        """Backward, average gradients over GPUs (rsl-rl's ``reduce_parameters``), clip, step."""
        self.optimizer.zero_grad()
        loss.backward()
        if self.is_multi_gpu:
            self.reduce_parameters()
        nn.utils.clip_grad_norm_(self.actor.parameters(), self.max_grad_norm)
        nn.utils.clip_grad_norm_(self.critic.parameters(), self.max_grad_norm)
        self.optimizer.step()

    # ---- the update -----------------------------------------------------------------------------

    def update(self) -> dict[str, float]:
        """Run the epochs of the four steps over the rollout and return the mean of every logged term."""
        kl_penalty_coef = self.current_kl_coef()
        sums: dict[str, torch.Tensor] = {}
        num_updates = 0
        for batch, extra in self._mini_batches():
            with torch.amp.autocast(  # type: ignore[attr-defined]
                device_type=torch.device(self.device).type, enabled=self.use_mixed_precision, dtype=torch.bfloat16
            ):
                actor_terms = self._actor_loss(batch, kl_penalty_coef)
                critic_terms = self._critic_loss(batch, extra)
            self._optimizer_step(actor_terms.total + self.value_loss_coef * critic_terms.total)
            for name, value in {**actor_terms.logs, **critic_terms.logs}.items():
                sums[name] = sums.get(name, 0.0) + value.detach().float()
            num_updates += 1
        self._update_normalizers()
        self.env_steps += self.storage.num_envs * self.storage.num_transitions_per_env * self.gpu_world_size
        self.storage.clear()
        loss_dict = {name: (total / max(num_updates, 1)).item() for name, total in sums.items()}
        loss_dict["kl_coef"] = kl_penalty_coef
        return loss_dict

    def _update_normalizers(self) -> None:
        """Update the observation normalizers from the whole rollout, as rsl-rl does after its epochs."""
        obs = self.storage.observations.flatten(0, 1)
        self.actor.update_normalization(obs)
        self.critic.update_normalization(obs)

    def save(self) -> dict:
        """rsl-rl's checkpoint dict plus the env-step counter of the KL schedule."""
        saved = super().save()
        saved["env_steps"] = self.env_steps
        return saved

    def load(self, loaded_dict: dict, load_cfg: dict | None, strict: bool) -> bool:
        """rsl-rl's load; the KL schedule resumes where it was when the iteration counter is loaded."""
        load_iteration = super().load(loaded_dict, load_cfg, strict)
        if (load_cfg is None or load_cfg.get("iteration")) and "env_steps" in loaded_dict:
            self.env_steps = int(loaded_dict["env_steps"])
        return load_iteration
