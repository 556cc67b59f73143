"""The batch-1 graph's self-distance kinematics as one warp kernel on the CPU.

At batch 1 on one CPU thread, the forward kinematics of the self-distance channel (a serial chain of
4 x 4 products, the capsule segments and the tool box's frame) are about thirty tiny torch ops, half of
the self distance's time; their arithmetic is a few hundred flops. :class:`SelfKinematics` computes the
same coefficients in one recorded warp launch (single thread) from the proprio vector:

- per capsule ``[-2 a, |a|^2, 1]`` and ``[w, -a.w, 0]`` (a = segment start, w = unit axis, base frame):
  a product with the homogeneous cells ``[x; y; z; 1; |p|^2]`` gives ``|p - a|^2`` and ``(p - a).w``;
- the tool box's ``[R^T, -(R^T t + offset), 0]`` (3 x 5): the same product gives the cells in the box
  frame; then the box's half size;
- for a model with the critic's path look-ahead (``PerceptionConfig.critic_path``), the same rows
  (without the half size) at each pose of the nominal path: the training world's damped-least-squares
  IK (``world.nominal_ik.diff_ik_step_batched``: the local log6 pose error, the wrist-roll unwinding,
  the speed caps, a Cholesky solve of ``J J^T + damping^2 I``, the joint-speed scale and the limits)
  stepped ``path_steps`` times from the current joints toward the target pose in the proprio vector
  (:class:`~toolaware_core.perception.path_lookahead.NominalPath`), in the same launch; with
  ``PerceptionConfig.path_target_motion`` step k steers toward the target moved on along the target
  velocity the call passes (zeros otherwise: the same path).

These are the values of :meth:`~toolaware_core.perception.batch1.Batch1Graph.self_coefficients`
(float32, tested against it); the frozen batch-1 graph takes them as an input and does the per-cell
part, which torch vectorizes. Not thread-safe: ``FrozenPerception`` calls it and its graph under one
lock. warp is imported lazily; :func:`available` says whether it loads.
"""

from __future__ import annotations

import threading
from typing import TYPE_CHECKING, Any, no_type_check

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


@no_type_check  # warp's kernel language: its stubs do not type vector arithmetic inside kernels
def _kernel() -> Any:
    """Build (once) the warp kernel; imports warp lazily (it prints on init)."""
    global _KERNEL
    with _LOCK:
        if _KERNEL is not None:
            return _KERNEL
        import warp as wp

        from toolaware_core.warp_setup import load_warp

        load_warp()  # quiet, initialized once

        @wp.func
        def chain_frames(
            q: wp.array(dtype=float),  # type: ignore[valid-type]  # (nq,)
            basis: wp.array(dtype=float, ndim=3),  # type: ignore[valid-type]  # (nq, 3, 16)
            nq: int,
            frames: wp.array(dtype=wp.mat44),  # type: ignore[valid-type]  # (nq + 1,) out
        ) -> int:
            T = wp.identity(n=4, dtype=float)
            frames[0] = T
            for j in range(nq):  # Rodrigues: A_j = [1, sin q, 1 - cos q] @ basis_j
                s = wp.sin(q[j])
                c = 1.0 - wp.cos(q[j])
                A = wp.mat44()
                for r in range(4):
                    for k in range(4):
                        e = r * 4 + k
                        A[r, k] = basis[j, 0, e] + s * basis[j, 1, e] + c * basis[j, 2, e]
                T = T @ A
                frames[j + 1] = T
            return 0

        @wp.func
        def write_rows(
            frames: wp.array(dtype=wp.mat44),  # type: ignore[valid-type]
            cap_frames: wp.array(dtype=wp.int32),  # type: ignore[valid-type]
            cap_pts: wp.array(dtype=float, ndim=3),  # type: ignore[valid-type]
            Tf: wp.mat44,
            offset: wp.vec3,
            n_caps: int,
            base: int,
            coef: wp.array(dtype=float),  # type: ignore[valid-type]
        ) -> int:
            for i in range(n_caps):  # rows [-2 a, |a|^2, 1], then [w, -a.w, 0]
                F = frames[cap_frames[i]]
                a = wp.vec3(0.0)
                w = wp.vec3(0.0)
                for r in range(3):
                    for k in range(4):
                        a[r] = a[r] + F[r, k] * cap_pts[i, k, 0]
                        w[r] = w[r] + F[r, k] * cap_pts[i, k, 1]
                o = base + i * 5
                coef[o + 0] = -2.0 * a[0]
                coef[o + 1] = -2.0 * a[1]
                coef[o + 2] = -2.0 * a[2]
                coef[o + 3] = wp.dot(a, a)
                coef[o + 4] = 1.0
                o = base + (n_caps + i) * 5
                coef[o + 0] = w[0]
                coef[o + 1] = w[1]
                coef[o + 2] = w[2]
                coef[o + 3] = -wp.dot(a, w)
                coef[o + 4] = 0.0
            for r in range(3):  # row r of [R^T, -(R^T t + offset), 0]
                o = base + (2 * n_caps + r) * 5
                for k in range(3):
                    coef[o + k] = Tf[k, r]
                rt = Tf[0, r] * Tf[0, 3] + Tf[1, r] * Tf[1, 3] + Tf[2, r] * Tf[2, 3]
                coef[o + 3] = -(rt + offset[r])
                coef[o + 4] = 0.0
            return 0

        @wp.func
        def log3(R: wp.mat33) -> wp.vec3:
            """``nominal_ik.log3``: the rotation vector, robust near 0 and pi."""
            vee = wp.vec3(R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1])
            s2 = wp.length(vee)
            theta = wp.atan2(s2, R[0, 0] + R[1, 1] + R[2, 2] - 1.0)
            factor = 0.5 + theta * theta / 12.0
            if theta >= 1.0e-4:
                factor = theta / (2.0 * wp.max(wp.sin(theta), 1.0e-12))
            out = vee * factor
            if theta > 3.14159265358979 - 1.0e-2:  # S = (R + R^T) / 2: the column of the largest diagonal
                cos_t = wp.cos(theta)
                k = int(0)  # noqa: UP018 - warp: a variable the branches reassign
                if R[1, 1] > R[k, k]:
                    k = 1
                if R[2, 2] > R[k, k]:
                    k = 2
                col = wp.vec3(0.5 * (R[0, k] + R[k, 0]), 0.5 * (R[1, k] + R[k, 1]), 0.5 * (R[2, k] + R[k, 2]))
                ckk = R[k, k]
                e = wp.vec3(1.0, 0.0, 0.0)
                if k == 1:
                    e = wp.vec3(0.0, 1.0, 0.0)
                if k == 2:
                    e = wp.vec3(0.0, 0.0, 1.0)
                col = col - cos_t * e
                ak = wp.sqrt(wp.max((ckk - cos_t) / wp.max(1.0 - cos_t, 1.0e-12), 0.0))
                axis = col / wp.max((1.0 - cos_t) * ak, 1.0e-12)
                axis = axis / wp.max(wp.length(axis), 1.0e-12)
                sign = 1.0
                if wp.dot(axis, vee) < 0.0:
                    sign = -1.0
                out = axis * (theta * sign)
            return out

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
            q: wp.array(dtype=float),  # type: ignore[valid-type]  # (nq,) scratch
            # the nominal path (``path_lookahead.NominalPath``); path_steps 0: none
            path_steps: int,
            target_start: int,
            axes: wp.array(dtype=wp.vec3),  # type: ignore[valid-type]  # (nq,) joint axes, joint frames
            limits: wp.array(dtype=float, ndim=2),  # type: ignore[valid-type]  # (3, nq) lower, upper, dq_max
            ik: wp.array(dtype=float),  # type: ignore[valid-type]  # gain, damping, ee, ang, fraction, margin, step_s
            jac: wp.array(dtype=float, ndim=2),  # type: ignore[valid-type]  # (6, nq) scratch
            chol: wp.array(dtype=float, ndim=2),  # type: ignore[valid-type]  # (6, 6) scratch
            vec: wp.array(dtype=float, ndim=2),  # type: ignore[valid-type]  # (2, 6) scratch
            dq: wp.array(dtype=float),  # type: ignore[valid-type]  # (nq,) scratch
            target_vel: wp.array(dtype=float),  # type: ignore[valid-type]  # (3,) target velocity [m/s]
            coef: wp.array(dtype=float),  # type: ignore[valid-type]  # out (module docstring)
        ) -> None:
            for j in range(nq):
                q[j] = proprio[j]
            chain_frames(q, basis, nq, frames)
            J = wp.mat44()
            for r in range(4):
                for k in range(4):
                    J[r, k] = joint_flange[r, k]
            off = wp.vec3(proprio[offset_start], proprio[offset_start + 1], proprio[offset_start + 2])
            write_rows(frames, cap_frames, cap_pts, frames[flange_frame] @ J, off, n_caps, 0, coef)
            n_rows = 2 * n_caps + 3
            for r in range(3):
                coef[n_rows * 5 + r] = 0.5 * proprio[size_start + r]
            if path_steps > 0:
                # the target pose: position and 6D rotation, re-orthonormalized (target_pose_from_proprio)
                i0 = target_start
                pt = wp.vec3(proprio[i0], proprio[i0 + 1], proprio[i0 + 2])
                c0 = wp.vec3(proprio[i0 + 3], proprio[i0 + 4], proprio[i0 + 5])
                c1 = wp.vec3(proprio[i0 + 6], proprio[i0 + 7], proprio[i0 + 8])
                x = c0 / wp.max(wp.length(c0), 1.0e-9)
                y = c1 - wp.dot(x, c1) * x
                y = y / wp.max(wp.length(y), 1.0e-9)
                z = wp.cross(x, y)
                Rt = wp.mat33(x[0], y[0], z[0], x[1], y[1], z[1], x[2], y[2], z[2])
                gain, damping, ee_speed, ang_speed = ik[0], ik[1], ik[2], ik[3]
                fraction, margin, step_s = ik[4], ik[5], ik[6]
                tv = wp.vec3(target_vel[0], target_vel[1], target_vel[2])
                for step in range(path_steps):
                    ptk = pt + tv * (step_s * float(step + 1))  # the target moved on (0 for a fixed one)
                    Tf = frames[flange_frame] @ J  # frames of q (the previous path pose)
                    pf = wp.vec3(Tf[0, 3], Tf[1, 3], Tf[2, 3])
                    R = wp.mat33(
                        Tf[0, 0],
                        Tf[0, 1],
                        Tf[0, 2],
                        Tf[1, 0],
                        Tf[1, 1],
                        Tf[1, 2],
                        Tf[2, 0],
                        Tf[2, 1],
                        Tf[2, 2],
                    )
                    for j in range(nq):  # the geometric Jacobian, base frame: [z x (p - p_j); z]
                        Fj = frames[j + 1]
                        Rj = wp.mat33(
                            Fj[0, 0],
                            Fj[0, 1],
                            Fj[0, 2],
                            Fj[1, 0],
                            Fj[1, 1],
                            Fj[1, 2],
                            Fj[2, 0],
                            Fj[2, 1],
                            Fj[2, 2],
                        )
                        zj = Rj @ axes[j]
                        lin = wp.cross(zj, pf - wp.vec3(Fj[0, 3], Fj[1, 3], Fj[2, 3]))
                        for r in range(3):
                            jac[r, j] = lin[r]
                            jac[3 + r, j] = zj[r]
                    # the local pose error log6(T^-1 T_target)
                    Rrel = wp.transpose(R) @ Rt
                    prel = wp.transpose(R) @ (ptk - pf)
                    wv = log3(Rrel)
                    theta = wp.length(wv)
                    half = theta / 2.0
                    cf = 1.0 / 12.0 + theta * theta / 720.0
                    if theta >= 1.0e-4:
                        cf = (1.0 - half * wp.cos(half) / wp.max(wp.sin(half), 1.0e-12)) / wp.max(
                            theta * theta, 1.0e-24
                        )
                    W = wp.skew(wv)
                    v_err = prel - 0.5 * (W @ prel) + cf * (W @ (W @ prel))
                    v_lin = (R @ v_err) * gain
                    w_ang = R @ wv
                    # the flange roll the long way round when the short way passes the last joint's limit
                    last = nq - 1
                    ax = wp.vec3(jac[3, last], jac[4, last], jac[5, last])
                    end = q[last] + wp.dot(w_ang, ax)
                    lo = limits[0, last] + margin
                    hi = limits[1, last] - margin
                    shift = 0.0
                    if end > hi + 1.0e-3 and end - 6.283185307179586 >= lo:
                        shift = -6.283185307179586
                    if end < lo - 1.0e-3 and end + 6.283185307179586 <= hi:
                        shift = shift + 6.283185307179586
                    v_ang = (w_ang + shift * ax) * gain
                    nl = wp.length(v_lin)
                    if nl > ee_speed:
                        v_lin = v_lin * (ee_speed / wp.max(nl, 1.0e-12))
                    na = wp.length(v_ang)
                    if na > ang_speed:
                        v_ang = v_ang * (ang_speed / wp.max(na, 1.0e-12))
                    for r in range(3):
                        vec[0, r] = v_lin[r]
                        vec[0, 3 + r] = v_ang[r]
                    # (J J^T + damping^2 I) x = v by Cholesky, then dq = J^T x
                    for r in range(6):
                        for c in range(r + 1):
                            acc = float(0.0)  # noqa: UP018 - warp: a loop-mutated variable
                            for j in range(nq):
                                acc += jac[r, j] * jac[c, j]
                            if r == c:
                                acc += damping * damping
                            for k in range(c):
                                acc -= chol[r, k] * chol[c, k]
                            if r == c:
                                chol[r, r] = wp.sqrt(wp.max(acc, 1.0e-30))
                            else:
                                chol[r, c] = acc / chol[c, c]
                    for r in range(6):  # forward: L y = v
                        acc = vec[0, r]
                        for k in range(r):
                            acc -= chol[r, k] * vec[1, k]
                        vec[1, r] = acc / chol[r, r]
                    for rr in range(6):  # back: L^T x = y (x overwrites y)
                        r = 5 - rr
                        acc = vec[1, r]
                        for k in range(r + 1, 6):
                            acc -= chol[k, r] * vec[1, k]
                        vec[1, r] = acc / chol[r, r]
                    scale = float(1.0)  # noqa: UP018 - warp: a loop-mutated variable
                    for j in range(nq):
                        acc = float(0.0)  # noqa: UP018 - warp: a loop-mutated variable
                        for r in range(6):
                            acc += jac[r, j] * vec[1, r]
                        dq[j] = acc
                        scale = wp.max(scale, wp.abs(acc) / (fraction * limits[2, j]))
                    for j in range(nq):
                        qj = q[j] + dq[j] / scale * step_s
                        q[j] = wp.min(wp.max(qj, limits[0, j] + margin), limits[1, j] - margin)
                    chain_frames(q, basis, nq, frames)
                    base = (n_rows + step * n_rows) * 5 + 3
                    write_rows(frames, cap_frames, cap_pts, frames[flange_frame] @ J, off, n_caps, base, coef)

        _KERNEL = self_coefficients
        return _KERNEL


class SelfKinematics:
    """``proprio (1, P) -> coef``: the batch-1 graph's self-distance coefficients (module docstring), then
    those of its nominal path's poses where the model has the path look-ahead, by one warp launch
    (:attr:`Batch1Graph.coefficients_len` values). Built from a :class:`Batch1Graph` with a self
    distance."""

    def __init__(self, graph: Batch1Graph) -> None:
        import warp as wp

        if not graph.has_self:
            raise ValueError("SelfKinematics: the graph has no self distance")
        kernel = _kernel()
        dev = "cpu"
        self.n_caps = int(graph.n_caps)
        nq = int(graph.nq)
        self.proprio = torch.zeros(int(graph.proprio_dim))
        self.coef = torch.zeros(graph.coefficients_len)
        self.target_velocity = torch.zeros(3)
        """The kernel's target velocity input (zeros unless a call passes one)."""
        # the arrays the launch reads and writes (each warp array holds its torch tensor)
        basis, cap_pts, jf = (
            t.detach().contiguous().clone() for t in (graph.fk_basis, graph.cap_pts, graph.T_joint_flange)
        )
        frames_idx = graph.cap_frames.to(torch.int32).contiguous().clone()
        steps = int(graph.path_steps)
        if steps > 0:  # the nominal path's joint axes, limits and gains
            axes = graph.path_axes.detach().contiguous().clone()
            limits = graph.path_limits.detach().contiguous().clone()
            ik = torch.tensor(graph.path_ik, dtype=torch.float32)
        else:
            axes, limits, ik = torch.zeros(nq, 3), torch.zeros(3, nq), torch.zeros(7)
        inputs = [
            wp.from_torch(self.proprio),
            wp.from_torch(basis),
            wp.from_torch(frames_idx, dtype=wp.int32),
            wp.from_torch(cap_pts),
            wp.from_torch(jf),
            nq,
            self.n_caps,
            int(graph.flange_frame),
            int(graph.size_start),
            int(graph.offset_start),
            wp.zeros(nq + 1, dtype=wp.mat44, device=dev),
            wp.zeros(nq, dtype=float, device=dev),
            steps,
            int(graph.target_start),
            wp.from_torch(axes, dtype=wp.vec3),
            wp.from_torch(limits),
            wp.from_torch(ik),
            wp.zeros((6, nq), dtype=float, device=dev),
            wp.zeros((6, 6), dtype=float, device=dev),
            wp.zeros((2, 6), dtype=float, device=dev),
            wp.zeros(nq, dtype=float, device=dev),
            wp.from_torch(self.target_velocity),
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

    def __call__(self, proprio: torch.Tensor, target_velocity: torch.Tensor | None = None) -> torch.Tensor:
        """The coefficients of ``proprio`` (1, P) or (P,); the returned tensor is overwritten by the
        next call (the caller reads it before that, under one lock with this call). ``target_velocity``
        (1, 3) or (3,) [m/s]: the nominal path steers toward the target moved on along it
        (``NominalPath``); None: a fixed target."""
        self.proprio.copy_(proprio.reshape(-1))
        if target_velocity is None:
            self.target_velocity.zero_()
        else:
            self.target_velocity.copy_(target_velocity.reshape(-1))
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
