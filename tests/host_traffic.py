"""A torch dispatch mode that records what an env step would do across the host–device line on a
GPU, found on the CPU: tensors made from host data (a list, a tuple, a NumPy array: a host-to-device
copy each step, which a CUDA graph cannot capture from unpaged memory), values read back to the host
(``.item()``, ``bool(t)``: a sync), data-dependent shapes (``nonzero``, masked selection) and the ops that read
back inside aten, where the mode cannot see it (``torch.normal`` with a tensor std checks ``std.min() >= 0`` on the
host: what ``torch.distributions.Normal.sample`` calls)."""

from __future__ import annotations

import collections
import traceback

import torch
from torch.utils._python_dispatch import TorchDispatchMode

READS_BACK = {"_local_scalar_dense", "nonzero", "masked_select", "is_nonzero", "item"}
RANDOM = {"normal", "uniform", "bernoulli", "randperm", "randint", "random", "multinomial", "rand", "randn",
          "exponential", "geometric", "cauchy", "log_normal"}  # fmt: skip
"""Random draws (ops named so, with or without a trailing ``_``), which a CUDA graph capture of the update refuses
from the default generator."""
READS_BACK_INSIDE = {("normal", "Tensor_Tensor"), ("normal", "float_Tensor"), ("normal", "Tensor_Tensor_out"),
                     ("normal", "float_Tensor_out")}  # fmt: skip
"""aten ops (name, overload) whose kernel reads a device value back before it launches anything."""


class HostTraffic(TorchDispatchMode):
    """``hits[(op, "file:line code")]``: how often each offending op ran, at the project's line."""

    def __init__(self) -> None:
        super().__init__()
        self.hits: collections.Counter = collections.Counter()
        self.random: collections.Counter = collections.Counter()
        """``random[op]``: how often each random draw ran (reported, not counted as host traffic)."""

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        out = func(*args, **(kwargs or {}))
        name = func.__name__.split(".")[0]
        if name.rstrip("_") in RANDOM:
            self.random[name] += 1
        moved = name == "_to_copy" and "device" in (kwargs or {})
        from_host = name == "lift_fresh" and out.dim() > 0  # 0-dim: a Python scalar, filled on the device
        masked = name in ("index", "index_put", "index_put_") and any(
            getattr(i, "dtype", None) is torch.bool for i in (args[1] if len(args) > 1 else ())
        )  # a boolean mask as an index: nonzero inside, a sync on a GPU
        inside = (name, func._overloadname) in READS_BACK_INSIDE
        if moved or from_host or masked or inside or name in READS_BACK:
            ours = [f for f in traceback.extract_stack() if "/legged_firl/" in f.filename]
            where = f"{ours[-1].filename.split('legged_firl/')[-1]}:{ours[-1].lineno} {ours[-1].line}" if ours else "?"
            self.hits[(name, where)] += 1
        return out
