"""The PPO update with every mini-batch step on the device, and on CUDA one graph replay per step.

Opt-in: ``algo.update_graph = true``: :class:`UpdateGraphMixin` for the algorithms whose update is rsl-rl's
(``ppo``, ``ppo_finsler``, ``riemannian_ppo``), :class:`StepwiseUpdateGraphMixin` for the stepwise ones
(``firl``, ``anf``, ``qr_ac``, ``cvar_ppo``; not ``qrl``, whose loss draws random pairs). rsl-rl's
update launches some hundreds of small kernels per mini-batch (forward and backward of actor and
critic, the losses, gradient clipping, Adam) and reads every logged loss back to the host; at 8192
worlds it took 0.21 s of a 0.58-s iteration on an H100, bound by launches, not by arithmetic.
:class:`UpdateGraphMixin` runs the same step, rsl-rl's formulas in rsl-rl's order with its shuffle
(one permutation for all epochs) and its adaptive learning rate, with no value leaving the device:
the learning rate is a tensor that Adam reads (``capturable`` on CUDA), the KL rule is a
``torch.where``, the logged losses are summed on the device and read once per update. On CUDA the
first :data:`WARMUP` steps of the first update run eagerly on a side stream, the next is captured and
every later step is a replay after the mini-batch's rows are copied into the graph's index buffer.
On the CPU the same body runs eagerly every step (the tests hold it against rsl-rl's update).

A replay reads the memory the capture saw, so: each update first copies the rollout into static
full-batch buffers (``compute_returns`` rebinds the advantages), and after rsl-rl's normaliser update
(which rebinds ``_std``) every rebound buffer of actor and critic is copied back into the tensor the
graph reads. rsl-rl's forward in its update samples actions it never uses (a random draw that a capture
refuses); this step updates the distribution without sampling. So one update from a rollout gives rsl-rl's
numbers up to the float32 rounding of the rate, and later rollouts draw other random numbers than they would
after rsl-rl's update (the tests hold both: one update against rsl-rl's, forty against its learning).
"""

from __future__ import annotations

import dataclasses

import torch
import torch.nn as nn
from rsl_rl.storage import RolloutStorage
from tensordict import TensorDict

from legged_firl.errors import ConfigError
from legged_firl.rl.alpha import RISK_ALPHA_GROUP
from legged_firl.rl.stepwise_ppo import StepwisePPO

WARMUP = 3
"""Eager mini-batch steps before the capture (cuBLAS handles, Adam's state and autograd's workspaces are made
then, outside the graph)."""


@dataclasses.dataclass
class _Static:
    """What the captured step reads and writes: full-batch copies of the rollout, the rows, the sums."""

    obs: TensorDict
    actions: torch.Tensor
    values: torch.Tensor
    returns: torch.Tensor
    advantages: torch.Tensor
    old_log_prob: torch.Tensor
    old_params: tuple[torch.Tensor, ...]
    rows: torch.Tensor
    """[mini-batch] long: the rows of the step's mini-batch."""
    buffers: dict[str, torch.Tensor]
    """Actor and critic buffers (``actor.…``, ``critic.…``) as the first step saw them."""
    sums: dict[str, torch.Tensor] = dataclasses.field(default_factory=dict)
    """Each logged loss term summed over the update's steps (0-dim tensors, made by the first eager step)."""
    extras: dict[str, torch.Tensor] = dataclasses.field(default_factory=dict)
    """Full-batch copies of the algorithm's extra per-transition tensors (the stepwise algorithms)."""
    kl_coef: torch.Tensor | None = None
    """The stepwise algorithms' KL-penalty coefficient of this update (0-dim)."""
    eager_steps: int = 0
    graph: torch.cuda.CUDAGraph | None = None
    fresh: bool = False
    """Capture anew at the next step (the Python values the step reads have moved since its capture)."""
    key: tuple | None = None
    """The stepwise algorithms' :meth:`~StepwiseUpdateGraphMixin._step_key` at the last capture."""


def _set_distribution(actor: nn.Module, observations: TensorDict) -> None:
    """rsl-rl's ``forward(stochastic_output=True)`` less its action sample: the distribution for ``observations``."""
    actor.distribution.update(actor.mlp(actor.get_latent(observations)))  # type: ignore[operator, union-attr]


def _adapt_rate(rate: torch.Tensor, kl: torch.Tensor, desired: float) -> None:
    """rsl-rl's adaptive rule on the device: the rate ÷ 1.5 (≥ 1e-5) above 2·desired KL, × 1.5 (≤ 1e-2) below half."""
    lower, higher = torch.clamp(rate / 1.5, min=1e-5), torch.clamp(rate * 1.5, max=1e-2)
    grow = (kl < desired / 2.0) & (kl > 0.0)
    rate.copy_(torch.where(kl > desired * 2.0, lower, torch.where(grow, higher, rate)))


def _add(s: _Static, terms: dict[str, torch.Tensor]) -> None:
    """Add each term (detached) to its running sum, made at the first (eager) step that logs it."""
    for name, value in terms.items():
        if name not in s.sums:
            s.sums[name] = torch.zeros((), device=value.device)
        s.sums[name] += value.detach().float()


class UpdateGraphMixin:
    """Algorithm mixin (before rsl-rl's PPO in the bases): rsl-rl's update on the device, graphed on CUDA."""

    update_graph: bool
    optimizer: torch.optim.Optimizer
    """rsl-rl's (the base class's); an Adam with a device-side rate once ``update_graph`` is on."""

    def __init__(self, *args: object, update_graph: bool = False, **kwargs: object) -> None:
        """Build the algorithm; with ``update_graph`` check what the graph cannot do and move the rate to the device."""
        super().__init__(*args, **kwargs)  # type: ignore[call-arg]
        self.update_graph = bool(update_graph)
        self._static: _Static | None = None
        if not self.update_graph:
            return
        s = self  # type: ignore[assignment]
        refused = {
            "multi-GPU training": s.is_multi_gpu,  # type: ignore[attr-defined]
            "recurrent models": s.actor.is_recurrent or s.critic.is_recurrent,  # type: ignore[attr-defined]
            "RND": s.rnd is not None,  # type: ignore[attr-defined]
            "symmetry augmentation": s.symmetry is not None,  # type: ignore[attr-defined]
            "mixed precision": s.use_mixed_precision,  # type: ignore[attr-defined]
            "an optimizer other than Adam with one parameter group": not (
                isinstance(s.optimizer, torch.optim.Adam) and len(s.optimizer.param_groups) == 1  # type: ignore[attr-defined]
            ),
        }
        for what, present in refused.items():
            if present:
                raise ConfigError(f"algo.update_graph=true is not allowed with {what}")
        self._rate_on_device()

    def _rate_on_device(self) -> None:
        """Replace the optimizer by an Adam whose learning rate is a device tensor, keeping its state."""
        old = self.optimizer  # type: ignore[attr-defined]
        group = old.param_groups[0]
        device = torch.device(self.device)  # type: ignore[attr-defined]
        cuda = device.type == "cuda"
        rate = torch.tensor(float(group["lr"]), dtype=torch.float32, device=device)
        new = torch.optim.Adam(
            group["params"], lr=rate, betas=group["betas"], eps=group["eps"], weight_decay=group["weight_decay"],
            amsgrad=group["amsgrad"], capturable=cuda, foreach=cuda,
        )  # fmt: skip
        for param, state in old.state.items():
            new.state[param] = {k: v.to(device, torch.float32) if k == "step" else v for k, v in state.items()}
        self.optimizer = new
        self._static = None

    def _make_static(self) -> _Static:
        st = self.storage  # type: ignore[attr-defined]
        mini_batch = st.num_envs * st.num_transitions_per_env // self.num_mini_batches  # type: ignore[attr-defined]
        modules = {"actor": self.actor, "critic": self.critic}  # type: ignore[attr-defined]
        return _Static(
            obs=st.observations.flatten(0, 1).clone(),
            actions=st.actions.flatten(0, 1).clone(),
            values=st.values.flatten(0, 1).clone(),
            returns=st.returns.flatten(0, 1).clone(),
            advantages=st.advantages.flatten(0, 1).clone(),
            old_log_prob=st.actions_log_prob.flatten(0, 1).clone(),
            old_params=tuple(p.flatten(0, 1).clone() for p in st.distribution_params),
            rows=torch.zeros(mini_batch, dtype=torch.long, device=self.device),  # type: ignore[attr-defined]
            buffers={f"{m}.{n}": b for m, mod in modules.items() for n, b in mod.named_buffers()},
        )

    def _fill(self, s: _Static) -> None:
        """Copy this rollout into the static buffers and zero the sums (a few copies per update)."""
        st = self.storage  # type: ignore[attr-defined]
        flat = st.observations.flatten(0, 1)
        for key in s.obs.keys():
            s.obs[key].copy_(flat[key])
        for dst, src in (
            (s.actions, st.actions), (s.values, st.values), (s.returns, st.returns),
            (s.advantages, st.advantages), (s.old_log_prob, st.actions_log_prob),
        ):  # fmt: skip
            dst.copy_(src.flatten(0, 1))
        for dst, src in zip(s.old_params, st.distribution_params):
            dst.copy_(src.flatten(0, 1))
        for total in s.sums.values():
            total.zero_()

    def _step(self, s: _Static) -> None:
        """One mini-batch step of rsl-rl's PPO on the rows in ``s.rows``; nothing is read back."""
        rows = s.rows
        obs = s.obs[rows]
        advantages = s.advantages[rows]
        if self.normalize_advantage_per_mini_batch:  # type: ignore[attr-defined]
            with torch.no_grad():
                advantages = (advantages - advantages.mean()) / (advantages.std() + 1e-8)
        actor, critic = self.actor, self.critic  # type: ignore[attr-defined]
        _set_distribution(actor, obs)
        log_prob = actor.get_output_log_prob(s.actions[rows])
        values = critic(obs)
        entropy = actor.output_entropy
        if self.desired_kl is not None and self.schedule == "adaptive":  # type: ignore[attr-defined]
            with torch.no_grad():
                old = tuple(p[rows] for p in s.old_params)
                kl = torch.mean(actor.get_kl_divergence(old, actor.output_distribution_params))
                _adapt_rate(self.optimizer.param_groups[0]["lr"], kl, self.desired_kl)  # type: ignore[attr-defined]
        clip = self.clip_param  # type: ignore[attr-defined]
        ratio = torch.exp(log_prob - torch.squeeze(s.old_log_prob[rows]))
        surrogate = -torch.squeeze(advantages) * ratio
        surrogate_clipped = -torch.squeeze(advantages) * torch.clamp(ratio, 1.0 - clip, 1.0 + clip)
        surrogate_loss = torch.max(surrogate, surrogate_clipped).mean()
        returns = s.returns[rows]
        if self.use_clipped_value_loss:  # type: ignore[attr-defined]
            old_values = s.values[rows]
            value_clipped = old_values + (values - old_values).clamp(-clip, clip)
            value_loss = torch.max((values - returns).pow(2), (value_clipped - returns).pow(2)).mean()
        else:
            value_loss = (returns - values).pow(2).mean()
        loss = surrogate_loss + self.value_loss_coef * value_loss - self.entropy_coef * entropy.mean()  # type: ignore[attr-defined]
        self._backward_and_step(loss)
        _add(s, {"value": value_loss, "surrogate": surrogate_loss, "entropy": entropy.mean()})

    def _backward_and_step(self, loss: torch.Tensor) -> None:
        """Backward, rsl-rl's gradient clipping of actor and critic, Adam's step."""
        loss.backward()
        nn.utils.clip_grad_norm_(self.actor.parameters(), self.max_grad_norm)  # type: ignore[attr-defined]
        nn.utils.clip_grad_norm_(self.critic.parameters(), self.max_grad_norm)  # type: ignore[attr-defined]
        self.optimizer.step()

    def _run_step(self, s: _Static) -> None:
        """The step eagerly (the CPU; the first CUDA steps, on a side stream), captured once, then replayed."""
        if s.graph is not None and not s.fresh:
            s.graph.replay()
            return
        cuda = torch.device(self.device).type == "cuda"  # type: ignore[attr-defined]
        if not cuda or s.eager_steps < WARMUP:
            self.optimizer.zero_grad(set_to_none=True)  # type: ignore[attr-defined]
            if cuda:
                side = torch.cuda.Stream()
                side.wait_stream(torch.cuda.current_stream())
                with torch.cuda.stream(side):
                    self._step(s)
                torch.cuda.current_stream().wait_stream(side)
            else:
                self._step(s)
            s.eager_steps += 1
            return
        self.optimizer.zero_grad(set_to_none=True)  # backward then writes fresh grads
        with torch.no_grad():  # free the last eager step's autograd graph, which the actor's distribution kept
            _set_distribution(self.actor, s.obs[s.rows])  # type: ignore[attr-defined]
        graph = torch.cuda.CUDAGraph()
        with torch.cuda.graph(graph):
            self._step(s)
        s.graph, s.fresh = graph, False
        graph.replay()  # a capture records the step without running it

    def _restore_buffers(self, s: _Static) -> None:
        """Copy buffers the normaliser update rebound back into the tensors the graph reads."""
        modules = {"actor": self.actor, "critic": self.critic}  # type: ignore[attr-defined]
        for key, kept in s.buffers.items():
            owner, name = key.split(".", 1)
            path, _, leaf = name.rpartition(".")
            module = modules[owner].get_submodule(path) if path else modules[owner]
            current = getattr(module, leaf)
            if current is not kept:
                kept.copy_(current)
                setattr(module, leaf, kept)

    _order_each_epoch = False
    """Draw a new permutation per epoch (``StepwisePPO``) instead of one for all epochs (rsl-rl)."""

    def update(self) -> dict[str, float]:
        """The base update (``update_graph`` off), or the same epochs of device-side steps."""
        if not self.update_graph:
            return super().update()  # type: ignore[misc]
        if self._static is None:
            self._static = self._make_static()
        s = self._static
        self._fill(s)
        self._begin_update(s)
        st = self.storage  # type: ignore[attr-defined]
        mini_batches, epochs = self.num_mini_batches, self.num_learning_epochs  # type: ignore[attr-defined]
        size = s.rows.numel()
        order = None
        for _ in range(epochs):
            if order is None or self._order_each_epoch:
                order = torch.randperm(mini_batches * size, device=self.device)  # type: ignore[attr-defined]
            for i in range(mini_batches):
                s.rows.copy_(order[i * size : (i + 1) * size])
                self._run_step(s)
        obs = st.observations.flatten(0, 1)
        self.actor.update_normalization(obs)  # type: ignore[attr-defined]
        self.critic.update_normalization(obs)  # type: ignore[attr-defined]
        self._restore_buffers(s)
        st.clear()
        self.learning_rate = float(self.optimizer.param_groups[0]["lr"])
        means = (torch.stack(list(s.sums.values())) / (epochs * mini_batches)).tolist()  # the update's one read
        return self._end_update(dict(zip(s.sums, means)))

    def _begin_update(self, s: _Static) -> None:
        """Per-update state the step reads, set before its first step (none for rsl-rl's update)."""

    def _end_update(self, loss_dict: dict[str, float]) -> dict[str, float]:
        """The update's bookkeeping after its steps; returns the logged terms."""
        return loss_dict

    def save(self) -> dict:
        """rsl-rl's checkpoint with the optimizer's rate as a number, loadable by an eager run."""
        saved = super().save()  # type: ignore[misc]
        if self.update_graph:
            for group in saved["optimizer_state_dict"]["param_groups"]:
                group.update(lr=float(group["lr"]), capturable=False, foreach=None)
        return saved

    def load(self, loaded_dict: dict, load_cfg: dict | None, strict: bool) -> bool:
        """rsl-rl's load, then (``update_graph``) the loaded optimizer state behind a device-side rate again."""
        load_iteration = super().load(loaded_dict, load_cfg, strict)  # type: ignore[misc]
        if self.update_graph:
            self.learning_rate = float(self.optimizer.param_groups[0]["lr"])  # type: ignore[attr-defined]
            self._rate_on_device()
        return load_iteration


class StepwiseUpdateGraphMixin(UpdateGraphMixin, StepwisePPO):
    """The same for :class:`~legged_firl.rl.stepwise_ppo.StepwisePPO` algorithms (a StepwisePPO itself, so that
    the mixin's ``__init__`` runs before rsl-rl's PPO, which calls no further ``__init__``).

    The step is the algorithm's own hooks (``_actor_loss``, ``_critic_loss``) on a batch cut from the static
    buffers, with a new permutation per epoch as ``StepwisePPO`` draws them. What those hooks read that moves
    between updates is either a tensor filled in place before the first step (the annealed KL coefficient) or
    named by :meth:`_step_key` (the Rockafellar–Uryasev loss's soft-risk α, a Python float); on CUDA the step is
    captured once and anew only when that key changes, and replayed otherwise. Not for algorithms whose losses
    draw random numbers (``qrl``), refused in the settings.
    """

    def _make_static(self) -> _Static:
        s = super()._make_static()
        s.extras = {name: t.flatten(0, 1).clone() for name, t in self._rollout_extras().items()}  # type: ignore[attr-defined]
        s.kl_coef = torch.zeros((), device=self.device)  # type: ignore[attr-defined]
        return s

    def _fill(self, s: _Static) -> None:
        super()._fill(s)
        for name, tensor in self._rollout_extras().items():  # type: ignore[attr-defined]
            s.extras[name].copy_(tensor.flatten(0, 1))

    _order_each_epoch = True

    def _policy_forward(self, observations: TensorDict) -> None:
        """Without ``update_graph`` rsl-rl's forward; with it, the distribution without the unused sample."""
        if self.update_graph:
            _set_distribution(self.actor, observations)
        else:
            super()._policy_forward(observations)

    def _adapt_learning_rate(self, kl_mean: torch.Tensor) -> None:
        """rsl-rl's adaptive rule; with ``update_graph`` on the device (the rate tensor Adam reads)."""
        if self.update_graph:
            _adapt_rate(self.optimizer.param_groups[0]["lr"], kl_mean, self.desired_kl)  # type: ignore[arg-type]
        else:
            super()._adapt_learning_rate(kl_mean)

    def _step(self, s: _Static) -> None:
        """One mini-batch step of the algorithm's losses on the rows in ``s.rows``; nothing is read back."""
        rows = s.rows
        batch = RolloutStorage.Batch(
            observations=s.obs[rows],
            actions=s.actions[rows],
            values=s.values[rows],
            advantages=s.advantages[rows],
            returns=s.returns[rows],
            old_actions_log_prob=s.old_log_prob[rows],
            old_distribution_params=tuple(p[rows] for p in s.old_params),
        )
        extra = {name: tensor[rows] for name, tensor in s.extras.items()}
        actor_terms = self._actor_loss(batch, s.kl_coef if s.kl_coef is not None else 0.0)
        critic_terms = self._critic_loss(batch, extra)  # type: ignore[attr-defined]
        self._backward_and_step(actor_terms.total + self.value_loss_coef * critic_terms.total)
        _add(s, {**actor_terms.logs, **critic_terms.logs})

    def _step_key(self) -> tuple:
        """The Python values the step reads that may move between updates (a capture holds them as constants).

        The critic's risk level where the critic loss reads it as a number: the Rockafellar–Uryasev VaR-head
        loss without α among the critic's inputs (the soft-risk schedule moves it each update early in a run).
        The quantile and batch losses read no such value; everything else the hooks read is fixed at
        construction or a tensor. An algorithm whose step reads another moving number must add it here.
        """
        critic = self.critic  # type: ignore[attr-defined]
        if getattr(self, "cvar_estimator", None) == "rockafellar_uryasev" and RISK_ALPHA_GROUP not in critic.obs_groups:
            return (float(critic.alpha),)
        return ()

    def _begin_update(self, s: _Static) -> None:
        """This update's KL coefficient into the step's tensor; a new capture if :meth:`_step_key` moved."""
        self._kl_penalty_coef = self.current_kl_coef()
        s.kl_coef.fill_(self._kl_penalty_coef)  # type: ignore[union-attr]
        key = self._step_key()
        if key != s.key:
            s.fresh, s.key = True, key

    def _end_update(self, loss_dict: dict[str, float]) -> dict[str, float]:
        """``StepwisePPO``'s bookkeeping: the env-step counter of the KL schedule, the coefficient logged."""
        st = self.storage
        self.env_steps += st.num_envs * st.num_transitions_per_env * self.gpu_world_size
        return {**loss_dict, "kl_coef": self._kl_penalty_coef}
