"""Batched mujoco-warp worlds with one captured graph per env step and zero-copy torch views."""

from __future__ import annotations

import os
import sys
import tempfile
import time
from dataclasses import dataclass

import mujoco
import mujoco_warp as mjw
import numpy as np
import torch
import warp as wp

from legged_firl.errors import InputError
from legged_firl.sim.step_graph import physics_in_torch_capture

PER_WORLD_FIELDS = ("geom_friction", "body_mass", "actuator_gainprm", "actuator_biasprm")
"""Model fields copied to one row per world so domain randomisation can differ between worlds."""

STATE_FIELDS = (
    "time",
    "qpos",
    "qvel",
    "act",
    "history",
    "plastic",
    "qacc_warmstart",
    "ctrl",
    "qfrc_applied",
    "xfrc_applied",
    "eq_active",
    "mocap_pos",
    "mocap_quat",
    "userdata",
    "tree_asleep",
)
"""``mjw.Data`` fields that carry over from one physics step to the next (MuJoCo's full integration
state, mjSTATE_INTEGRATION, plus the sleep counters); everything else a step recomputes from them."""


_NO_CUDA_DRIVER = "Warp CUDA warning: Could not find or load the NVIDIA CUDA driver"


def init_warp(device: str) -> None:
    """Initialise warp (once; later calls do nothing) without its start-up chatter.

    Warp's greeting and per-module load timings are info messages (log level raised to warnings).
    On a ``cpu`` device warp's native CUDA probe still prints "Warp CUDA warning: Could not find or
    load the NVIDIA CUDA driver" to the process's stderr on a machine without a driver, so an error
    that should be one line becomes two; the probe's stderr is captured at the file-descriptor
    level and every other line it printed is passed on.
    """
    wp.config.log_level = wp.LOG_WARNING
    if device != "cpu":
        wp.init()
        return
    sys.stderr.flush()
    saved = os.dup(2)
    with tempfile.TemporaryFile() as captured:
        os.dup2(captured.fileno(), 2)
        try:
            wp.init()
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            captured.seek(0)
            lines = captured.read().decode(errors="replace").splitlines(keepends=True)
            sys.stderr.write("".join(line for line in lines if not line.startswith(_NO_CUDA_DRIVER)))


def resolve_device(device: str) -> str:
    """Check a user's device string (``cpu``, ``cuda``, ``cuda:I``) against this machine."""
    if device == "cpu":
        return device
    if device == "cuda" or (device.startswith("cuda:") and device[5:].isdigit()):
        if not torch.cuda.is_available():
            raise InputError(f"--device {device}: no CUDA GPU is available on this machine; allowed here: cpu")
        index = int(device[5:]) if ":" in device else torch.cuda.current_device()
        if index >= torch.cuda.device_count():
            raise InputError(f"--device {device}: only {torch.cuda.device_count()} GPU(s) (cuda:0..)")
        return f"cuda:{index}"
    raise InputError(f"--device {device!r} is not allowed; allowed: cpu, cuda, cuda:I")


@dataclass
class CompileReport:
    """How long building the worlds took (the first mujoco-warp step compiles kernels)."""

    put_s: float
    first_step_s: float
    capture_s: float


class SimWorld:
    """``num_worlds`` copies of one MuJoCo model stepped together on warp's ``cpu`` or CUDA device.

    One call to :meth:`step` replays a captured graph holding ``decimation`` physics substeps
    (a CUDA graph on GPU, a warp CPU graph on CPU). Torch tensors returned by the view
    properties alias warp's memory, so writes go straight into the simulator and the captured
    graph never sees a moved array: never rebind them, write into them in place.
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        num_worlds: int,
        device: str = "cpu",
        decimation: int = 4,
        nconmax: int = 24,
        njmax: int = 128,
        capture: bool = True,
    ) -> None:
        """Put ``model`` on the device for ``num_worlds`` worlds and capture one env step."""
        init_warp(device)
        self.mj_model = model
        self.num_worlds = num_worlds
        self.device = device
        self.decimation = decimation
        self.dt = model.opt.timestep * decimation
        """Control interval (s)."""
        self.wp_device = wp.get_device(device)

        mj_data = mujoco.MjData(model)
        if model.nkey > 0:
            mujoco.mj_resetDataKeyframe(model, mj_data, 0)
        mujoco.mj_forward(model, mj_data)

        start = time.perf_counter()
        with wp.ScopedDevice(self.wp_device):
            self.model = mjw.put_model(model)
            # Hitting the solver's iteration caps is expected with few iterations (speed). A box
            # lying on the heightfield (a robot that has fallen: base/thigh contact ends the
            # episode) exceeds mujoco-warp's 50 contacts per hfield pair; the dropped contacts
            # belong to a terminated world. Warnings about njmax / nconmax overflow stay on.
            quiet = mjw.OverflowType.ITERATIONS | mjw.OverflowType.LS_ITERATIONS | mjw.OverflowType.HFIELD
            self.model.opt.warn_overflow = int(mjw.OverflowType.ALL & ~quiet)
            self.data = mjw.put_data(model, mj_data, nworld=num_worlds, nconmax=nconmax, njmax=njmax)
            self.njmax = njmax
            """Constraint rows per world; a world needing more loses the rest for that step."""
            self.naconmax = int(self.data.naconmax)
            """Contacts across all worlds (nconmax · worlds); past it, contacts of any world are dropped."""
            self._expand_per_world_fields()
        put_s = time.perf_counter() - start

        self.qpos0 = torch.as_tensor(mj_data.qpos, dtype=torch.float32, device=device).clone()  # [nq]
        self._graph = None
        start = time.perf_counter()
        self._run_eager()  # compiles every kernel of this model (cached in ~/.cache/warp)
        wp.synchronize_device(self.wp_device)
        first_step_s = time.perf_counter() - start
        start = time.perf_counter()
        if capture:
            self._graph = self.capture(self._substeps)
        self.compile_report = CompileReport(put_s, first_step_s, time.perf_counter() - start)
        self._make_views()

    def capture(self, fn) -> wp.Graph:
        """Capture the warp launches of ``fn()`` as one graph on warp's own stream of this device.

        A CUDA graph cannot be captured on CUDA's legacy default stream, which is torch's current
        stream in a plain script, so capture (and :meth:`launch`) use warp's device stream instead.
        """
        with wp.ScopedDevice(self.wp_device):
            with wp.ScopedCapture(device=self.wp_device) as cap:
                fn()
        return cap.graph

    def launch(self, graph: wp.Graph) -> None:
        """Replay ``graph`` on warp's stream, ordered after and before torch's current stream.

        Torch writes the actions and resets on its own stream and reads the observations there;
        without the two waits the graph could read stale inputs or torch stale outputs, silently.
        """
        if not self.wp_device.is_cuda:
            wp.capture_launch(graph)
            return
        torch_stream = wp.stream_from_torch(torch.cuda.current_stream(self.device))
        warp_stream = self.wp_device.stream
        warp_stream.wait_stream(torch_stream)
        wp.capture_launch(graph, stream=warp_stream)
        torch_stream.wait_stream(warp_stream)

    def _run_eager(self) -> None:
        """Uncaptured substeps, ordered with torch's stream like :meth:`launch`."""
        if not self.wp_device.is_cuda:
            with wp.ScopedDevice(self.wp_device):
                self._substeps()
            return
        torch_stream = wp.stream_from_torch(torch.cuda.current_stream(self.device))
        warp_stream = self.wp_device.stream
        warp_stream.wait_stream(torch_stream)
        with wp.ScopedDevice(self.wp_device), wp.ScopedStream(warp_stream):
            self._substeps()
        torch_stream.wait_stream(warp_stream)

    def _expand_per_world_fields(self) -> None:
        for name in PER_WORLD_FIELDS:
            arr = getattr(self.model, name)
            host = arr.numpy()  # [1, n, ...]
            tiled = np.ascontiguousarray(np.repeat(host, self.num_worlds, axis=0))
            setattr(self.model, name, wp.array(tiled, dtype=arr.dtype, device=self.wp_device))

    def _substeps(self) -> None:
        for _ in range(self.decimation):
            mjw.step(self.model, self.data)

    def _make_views(self) -> None:
        t = wp.to_torch
        d, m = self.data, self.model
        self.qpos = t(d.qpos)  # [N, nq]
        self.qvel = t(d.qvel)  # [N, nv]
        self.ctrl = t(d.ctrl)  # [N, nu]
        self.qacc_warmstart = t(d.qacc_warmstart)  # [N, nv]
        self.xfrc_applied = t(d.xfrc_applied)  # [N, nbody, 6]
        self.sensordata = t(d.sensordata)  # [N, nsensordata]
        self.actuator_force = t(d.actuator_force)  # [N, nu]
        self.geom_xpos = t(d.geom_xpos)  # [N, ngeom, 3]
        self.geom_xmat = t(d.geom_xmat)  # [N, ngeom, 3, 3]
        self.xpos = t(d.xpos)  # [N, nbody, 3]
        self.time = t(d.time)  # [N]
        self.nefc = t(d.nefc)  # [N] constraint rows the last physics step asked for
        self.nacon = t(d.nacon)  # [1] contacts detected in the last physics step, all worlds
        dev = self.qpos.device
        self.constraint_overflows = torch.zeros((), dtype=torch.long, device=dev)
        """World-intervals that ended with more constraint rows than ``njmax`` (counted on the device)."""
        self.contact_overflows = torch.zeros((), dtype=torch.long, device=dev)
        """Control intervals that ended with more contacts than ``naconmax`` across all worlds."""
        self.geom_friction = t(m.geom_friction)  # [N, ngeom, 3]
        self.body_mass = t(m.body_mass)  # [N, nbody]
        self.actuator_gainprm = t(m.actuator_gainprm)  # [N, nu, 10]
        self.actuator_biasprm = t(m.actuator_biasprm)  # [N, nu, 10]

    def step(self) -> None:
        """Advance every world by one control interval (``decimation`` physics steps)."""
        if self.wp_device.is_cuda and torch.cuda.is_current_stream_capturing():
            physics_in_torch_capture(self.wp_device, self._substeps)  # a whole env step being captured
        elif self._graph is not None:
            self.launch(self._graph)
        else:
            self._run_eager()
        # mujoco-warp only prints overflows; these counters make them a logged number. They see the
        # last substep of the interval (an earlier substep's overflow that cleared is not counted).
        self.constraint_overflows += (self.nefc > self.njmax).sum()
        self.contact_overflows += (self.nacon > self.naconmax).sum()

    def reset_worlds(self, mask: torch.Tensor, qpos: torch.Tensor, qvel: torch.Tensor) -> None:
        """Overwrite the state of the worlds where ``mask`` ([N] bool) is set; others are untouched.

        ``qpos`` [N, nq] and ``qvel`` [N, nv] hold the new states (rows of unmasked worlds are
        ignored). Applied forces and the solver warm start of reset worlds are cleared too.
        """
        m = mask.unsqueeze(-1)
        self.qpos.copy_(torch.where(m, qpos, self.qpos))
        self.qvel.copy_(torch.where(m, qvel, self.qvel))
        self.qacc_warmstart.masked_fill_(m, 0.0)
        self.xfrc_applied.masked_fill_(m.unsqueeze(-1), 0.0)

    def state_dict(self) -> dict[str, torch.Tensor]:
        """Copies of everything the next step depends on: :data:`STATE_FIELDS` of the data, the
        per-world randomised model fields and the overflow counters (empty fields are skipped)."""
        state = {}
        for source, names in ((self.data, STATE_FIELDS), (self.model, PER_WORLD_FIELDS)):
            for name in names:
                arr = getattr(source, name, None)
                if arr is not None and arr.size > 0:
                    state[name] = wp.to_torch(arr).clone()
        state["constraint_overflows"] = self.constraint_overflows.clone()
        state["contact_overflows"] = self.contact_overflows.clone()
        return state

    def load_state_dict(self, state: dict[str, torch.Tensor]) -> None:
        """Write a :meth:`state_dict` back in place (the captured graph keeps its arrays).

        Raises ``InputError`` if the saved fields or their shapes differ from these worlds'."""
        mine = self.state_dict()
        if set(state) != set(mine):
            raise InputError(f"saved simulator state has fields {sorted(state)}, these worlds {sorted(mine)}")
        for name, value in state.items():
            if tuple(value.shape) != tuple(mine[name].shape):
                raise InputError(
                    f"saved simulator field {name} has shape {tuple(value.shape)}, these worlds {tuple(mine[name].shape)}"
                )
        for source, names in ((self.data, STATE_FIELDS), (self.model, PER_WORLD_FIELDS)):
            for name in names:
                if name in state:
                    wp.to_torch(getattr(source, name)).copy_(state[name])
        self.constraint_overflows.copy_(state["constraint_overflows"])
        self.contact_overflows.copy_(state["contact_overflows"])

    def sensor_slice(self, name: str) -> slice:
        """Columns of :attr:`sensordata` belonging to sensor ``name``."""
        sensor = self.mj_model.sensor(name)
        adr = int(sensor.adr[0])
        return slice(adr, adr + int(sensor.dim[0]))
