"""The batch-1 graph's self-distance kinematics as one warp kernel on the CPU.

At batch 1 on one CPU thread, the forward kinematics of the self-distance channel (a serial chain of
4 x 4 products, the capsule segments and the tool box's frame) are about thirty tiny torch ops, half of
the self distance's time; their arithmetic is a few hundred flops. :class:`SelfKinematics` computes the
same coefficients in one recorded warp launch (single thread) from the proprio vector:

- per capsule ``[-2 a, |a|^2, 1]`` and ``[w, -a.w, 0]`` (a = segment start, w = unit axis, base frame):
  a product with the homogeneous cells ``[x; y; z; 1; |p|^2]`` gives ``|p - a|^2`` and ``(p - a).w``;
- the tool box's ``[R^T, -(R^T t + offset), 0]`` (3 x 5): the same product gives the cells in the box
  frame; then the box's half size.

These are the values of :meth:`~toolaware_core.perception.batch1.Batch1Graph.self_coefficients`
(float32, tested against it); the frozen batch-1 graph takes them as an input and does the per-cell
part, which torch vectorizes. Not thread-safe: ``FrozenPerception`` calls it and its graph under one
lock. warp is imported lazily; :func:`available` says whether it loads.
"""

from __future__ import annotations

import threading
from typing import TYPE_CHECKING, Any

import torch

if TYPE_CHECKING:
    from toolaware_core.perception.batch1 import Batch1Graph

_KERNEL: Any = None
_LOCK = threading.Lock()
_NO_COPY = (
    "SelfKinematics cannot be copied or pickled: its packed launch points at its own buffers, so a copy "
    "would read the original's; build a new one (or a new FrozenPerception) from the model"
)


def available() -> bool:
    """Whether warp imports and initializes on the CPU (else the graph's own torch kinematics run)."""
    try:
        _kernel()
    except Exception:  # noqa: BLE001 - no warp, or it cannot initialize: the torch path serves
        return False
    return True


def _kernel() -> Any:
    """Build (once) the warp kernel; imports warp lazily (it prints on init)."""
    global _KERNEL
    with _LOCK:
        if _KERNEL is not None:
            return _KERNEL
        from toolaware_core.warp_setup import load_warp

        wp = load_warp()

        @wp.kernel
        def self_coefficients(
            proprio: wp.array(dtype=float),  # type: ignore[valid-type]
            basis: wp.array(dtype=float, ndim=3),  # type: ignore[valid-type]  # (nq, 3, 16)
            cap_frames: wp.array(dtype=wp.int32),  # type: ignore[valid-type]  # (C,) 0 = base
            cap_pts: wp.array(dtype=float, ndim=3),  # type: ignore[valid-type]  # (C, 4, 2)
            joint_flange: wp.array(dtype=float, ndim=2),  # type: ignore[valid-type]  # (4, 4)
            nq: int,
            n_caps: int,
            flange_frame: int,
            size_start: int,
            offset_start: int,
            frames: wp.array(dtype=wp.mat44),  # type: ignore[valid-type]  # (nq + 1,) scratch
            coef: wp.array(dtype=float),  # type: ignore[valid-type]  # (5 (2 C + 3) + 3,) out
        ) -> None:
            T = wp.identity(n=4, dtype=float)
            frames[0] = T
            for j in range(nq):  # Rodrigues: A_j = [1, sin q, 1 - cos q] @ basis_j
                s = wp.sin(proprio[j])
                c = 1.0 - wp.cos(proprio[j])
                A = wp.mat44()
                for r in range(4):
                    for k in range(4):
                        e = r * 4 + k
                        A[r, k] = basis[j, 0, e] + s * basis[j, 1, e] + c * basis[j, 2, e]
                T = T @ A
                frames[j + 1] = T
            for i in range(n_caps):
                F = frames[cap_frames[i]]
                a = wp.vec3(0.0)
                w = wp.vec3(0.0)
                for r in range(3):
                    for k in range(4):
                        a[r] = a[r] + F[r, k] * cap_pts[i, k, 0]
                        w[r] = w[r] + F[r, k] * cap_pts[i, k, 1]
                o = i * 5
                coef[o + 0] = -2.0 * a[0]
                coef[o + 1] = -2.0 * a[1]
                coef[o + 2] = -2.0 * a[2]
                coef[o + 3] = wp.dot(a, a)
                coef[o + 4] = 1.0
                o = (n_caps + i) * 5
                coef[o + 0] = w[0]
                coef[o + 1] = w[1]
                coef[o + 2] = w[2]
                coef[o + 3] = -wp.dot(a, w)
                coef[o + 4] = 0.0
            J = wp.mat44()
            for r in range(4):
                for k in range(4):
                    J[r, k] = joint_flange[r, k]
            Tf = frames[flange_frame] @ J
            for r in range(3):  # row r of [R^T, -(R^T t + offset), 0], then the half size
                o = (2 * n_caps + r) * 5
                for k in range(3):
                    coef[o + k] = Tf[k, r]
                rt = Tf[0, r] * Tf[0, 3] + Tf[1, r] * Tf[1, 3] + Tf[2, r] * Tf[2, 3]
                coef[o + 3] = -(rt + proprio[offset_start + r])
                coef[o + 4] = 0.0
                coef[(2 * n_caps + 3) * 5 + r] = 0.5 * proprio[size_start + r]

        _KERNEL = self_coefficients
        return _KERNEL


class SelfKinematics:
    """``proprio (1, P) -> coef (5 (2 C + 3) + 3,)``: the batch-1 graph's self-distance coefficients (module
    docstring) by one warp launch. Built from a :class:`Batch1Graph` with a self distance."""

    def __init__(self, graph: Batch1Graph) -> None:
        import warp as wp

        if not graph.has_self:
            raise ValueError("SelfKinematics: the graph has no self distance")
        kernel = _kernel()
        dev = "cpu"
        self.n_caps = int(graph.n_caps)
        self.proprio = torch.zeros(int(graph.proprio_dim))
        self.coef = torch.zeros(5 * (2 * self.n_caps + 3) + 3)
        # the arrays the launch reads and writes (each warp array holds its torch tensor)
        basis, cap_pts, jf = (
            t.detach().contiguous().clone() for t in (graph.fk_basis, graph.cap_pts, graph.T_joint_flange)
        )
        frames_idx = graph.cap_frames.to(torch.int32).contiguous().clone()
        inputs = [
            wp.from_torch(self.proprio),
            wp.from_torch(basis),
            wp.from_torch(frames_idx, dtype=wp.int32),
            wp.from_torch(cap_pts),
            wp.from_torch(jf),
            int(graph.nq),
            self.n_caps,
            int(graph.flange_frame),
            int(graph.size_start),
            int(graph.offset_start),
            wp.zeros(int(graph.nq) + 1, dtype=wp.mat44, device=dev),
            wp.from_torch(self.coef),
        ]
        self._inputs = inputs  # the launch record holds raw pointers: keep every array alive with it
        # recorded once: a replay skips most of wp.launch's per-call argument packing
        self._launch = wp.launch(kernel, dim=1, inputs=inputs, device=dev, record_cmd=True)
        self._launch.launch()  # once through warp (which caches the argument struct's type)
        self._forward = _direct_call(self._launch)
        """The kernel's compiled entry with its argument struct packed once (every array is fixed), or
        None where this warp's launch record lacks the fields (then ``Launch.launch`` packs per call)."""

    def __deepcopy__(self, memo: dict[int, Any]) -> SelfKinematics:
        raise TypeError(_NO_COPY)

    def __reduce__(self) -> Any:
        raise TypeError(_NO_COPY)

    def __call__(self, proprio: torch.Tensor) -> torch.Tensor:
        """The coefficients of ``proprio`` (1, P) or (P,); the returned tensor is overwritten by the
        next call (the caller reads it before that, under one lock with this call)."""
        self.proprio.copy_(proprio.reshape(-1))
        if self._forward is not None:
            self._forward()
        else:
            self._launch.launch()
        return self.coef


class _DirectCall:
    """Runs a recorded CPU launch through its compiled entry point, the argument struct packed once."""

    def __init__(self, forward: Any, bounds: Any, packed: Any, keep: tuple[Any, ...]) -> None:
        self._forward, self._bounds, self._packed = forward, bounds, packed
        self._keep = keep  # the struct and the arrays it points to live as long as this object

    def __call__(self) -> None:
        self._forward(self._bounds, self._packed)


def _direct_call(launch: Any) -> _DirectCall | None:
    """The direct call of a recorded CPU launch that ran once: what ``warp``'s ``invoke`` does on
    every replay, less packing the argument struct again (about 20 us of Python per call at batch 1,
    most of the kernel's cost; every array here is fixed); None if the record lacks the fields of warp
    1.19 (the project's pinned version), and then ``Launch.launch`` serves."""
    import ctypes

    try:
        params = launch.params
        key = (tuple(type(p) for p in params[1:]), False)
        args_type, fields = launch.kernel._invoke_cache[key]
        args = args_type()
        for i, f in enumerate(fields):
            setattr(args, f[0], params[1 + i])
        forward = launch.hooks.forward
        bounds, packed = ctypes.byref(params[0]), ctypes.byref(args)
    except (AttributeError, KeyError, TypeError, IndexError, ValueError):
        return None
    return _DirectCall(forward, bounds, packed, (params, args))
