"""rsl-rl's PPO update with every mini-batch step on the device, and on CUDA one graph replay per step.

Opt-in: ``algo.update_graph = true`` (``ppo`` and ``ppo_finsler``, whose update is rsl-rl's). rsl-rl's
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
from tensordict import TensorDict

from legged_firl.errors import ConfigError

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
    sums: torch.Tensor
    """[3]: value loss, surrogate loss and entropy summed over the update's steps."""
    buffers: dict[str, torch.Tensor]
    """Actor and critic buffers (``actor.…``, ``critic.…``) as the first step saw them."""
    eager_steps: int = 0
    graph: torch.cuda.CUDAGraph | None = None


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
            sums=torch.zeros(3, device=self.device),  # type: ignore[attr-defined]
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
        s.sums.zero_()

    def _step(self, s: _Static) -> None:
        """One mini-batch step of rsl-rl's PPO on the rows in ``s.rows``; nothing is read back."""
        rows = s.rows
        obs = s.obs[rows]
        advantages = s.advantages[rows]
        if self.normalize_advantage_per_mini_batch:  # type: ignore[attr-defined]
            with torch.no_grad():
                advantages = (advantages - advantages.mean()) / (advantages.std() + 1e-8)
        actor, critic = self.actor, self.critic  # type: ignore[attr-defined]
        actor.distribution.update(actor.mlp(actor.get_latent(obs)))  # rsl-rl's forward, less its unused sample
        log_prob = actor.get_output_log_prob(s.actions[rows])
        values = critic(obs)
        entropy = actor.output_entropy
        if self.desired_kl is not None and self.schedule == "adaptive":  # type: ignore[attr-defined]
            with torch.no_grad():
                old = tuple(p[rows] for p in s.old_params)
                kl = torch.mean(actor.get_kl_divergence(old, actor.output_distribution_params))
                rate = self.optimizer.param_groups[0]["lr"]  # type: ignore[attr-defined]
                desired = self.desired_kl  # type: ignore[attr-defined]
                lower, higher = torch.clamp(rate / 1.5, min=1e-5), torch.clamp(rate * 1.5, max=1e-2)
                grow = (kl < desired / 2.0) & (kl > 0.0)
                rate.copy_(torch.where(kl > desired * 2.0, lower, torch.where(grow, higher, rate)))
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
        loss.backward()
        nn.utils.clip_grad_norm_(actor.parameters(), self.max_grad_norm)  # type: ignore[attr-defined]
        nn.utils.clip_grad_norm_(critic.parameters(), self.max_grad_norm)  # type: ignore[attr-defined]
        self.optimizer.step()  # type: ignore[attr-defined]
        s.sums += torch.stack([value_loss.detach(), surrogate_loss.detach(), entropy.mean().detach()])

    def _run_step(self, s: _Static) -> None:
        """The step eagerly (the CPU; the first CUDA steps, on a side stream), captured once, then replayed."""
        if s.graph is not None:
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
        actor = self.actor  # type: ignore[attr-defined]
        with torch.no_grad():  # free the last eager step's autograd graph, which the actor's distribution kept
            actor.distribution.update(actor.mlp(actor.get_latent(s.obs[s.rows])))
        graph = torch.cuda.CUDAGraph()
        with torch.cuda.graph(graph):
            self._step(s)
        s.graph = graph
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

    def update(self) -> dict[str, float]:
        """rsl-rl's update (``update_graph`` off), or the same epochs of device-side steps."""
        if not self.update_graph:
            return super().update()  # type: ignore[misc]
        if self._static is None:
            self._static = self._make_static()
        s = self._static
        self._fill(s)
        st = self.storage  # type: ignore[attr-defined]
        mini_batches, epochs = self.num_mini_batches, self.num_learning_epochs  # type: ignore[attr-defined]
        size = s.rows.numel()
        order = torch.randperm(mini_batches * size, requires_grad=False, device=self.device)  # type: ignore[attr-defined]
        for _ in range(epochs):
            for i in range(mini_batches):
                s.rows.copy_(order[i * size : (i + 1) * size])
                self._run_step(s)
        obs = st.observations.flatten(0, 1)
        self.actor.update_normalization(obs)  # type: ignore[attr-defined]
        self.critic.update_normalization(obs)  # type: ignore[attr-defined]
        self._restore_buffers(s)
        value, surrogate, entropy = (s.sums / (epochs * mini_batches)).tolist()  # the update's one read-back
        self.learning_rate = float(self.optimizer.param_groups[0]["lr"])  # type: ignore[attr-defined]
        st.clear()
        return {"value": value, "surrogate": surrogate, "entropy": entropy}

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
