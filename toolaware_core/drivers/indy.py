"""Neuromeka Indy7 over IndyDCP3 (gRPC), on Neuromeka's own client (``pip install toolaware[indy]``).

The driver streams absolute joint targets through IndyDCP3's joint teleoperation mode
(``StartTeleOp(TELE_JOINT_ABSOLUTE)`` then one ``MoveTeleJ`` per control tick) and reads the
measured joints from the real-time data channel (``GetControlData``). IndyDCP3 speaks degrees;
this module speaks radians at its boundary.

Every call carries a deadline (:attr:`IndyConfig.timeout_s`): the vendor client sets none, so
the channels are the client's own ``grpc.insecure_channel`` wrapped by a deadline interceptor.
The client's methods (``get_robot_data``, ``start_teleop``, ``movetelej_abs``, ``stop_motion``,
``stop_teleop``) run unchanged on them. Failures become :class:`RobotConnectionError` (refused or
dropped), :class:`RobotTimeoutError` (no answer in time) or :class:`RobotFaultError` (the robot
reports an error state or refuses a command); the real loop then commands a hold.

Addresses: ``"192.168.0.10"`` uses the standard IndyDCP3 ports (control 20001, real-time data
20004; robot index 1: 30001, 30004); ``"host:port"`` sends every service to that one port (the fake
controller of :mod:`toolaware_core.drivers.fake_indy`, or a tunnel).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from toolaware_core.drivers.base import JointState
from toolaware_core.drivers.errors import (
    DriverError,
    DriverNotInstalled,
    RobotConnectionError,
    RobotFaultError,
    RobotTimeoutError,
)

INSTALL_HINT = "pip install 'toolaware[indy]' (or: pip install --no-deps neuromeka==3.5.0.11 netifaces2)"

CONTROL_PORTS = (20001, 30001)
"""IndyDCP3 control service port, per robot index."""
RTDE_PORTS = (20004, 30004)
"""IndyDCP3 real-time data exchange port, per robot index."""

READY_STATES = ("OP_IDLE", "OP_MOVING", "TELE_OP", "TRAJ_MOVING")
"""Operation states in which targets may be streamed; every other state is a fault."""


@dataclass(frozen=True)
class IndyConfig:
    """Where the Indy controller is and how the driver talks to it."""

    address: str = "192.168.0.10"
    """``host`` (standard IndyDCP3 ports) or ``host:port`` (every service on one port)."""
    index: int = 0
    """Robot index on the controller: 0 (ports 2000x) or 1 (ports 3000x)."""
    timeout_s: float = 0.1
    """Deadline of every call [s]; a late answer is a :class:`RobotTimeoutError`."""
    vel_ratio: float = 0.8
    """``MoveTeleJ`` velocity ratio of the controller's teleop interpolator, in (0, 1]."""
    acc_ratio: float = 7.0
    """``MoveTeleJ`` acceleration ratio of the controller's teleop interpolator, > 0."""
    nq: int = 6
    """Number of joints the controller must report."""

    def __post_init__(self) -> None:
        host, _ = parse_address(self.address)
        if self.index not in (0, 1):
            raise DriverError(f"IndyConfig.index: got {self.index!r}; allowed: 0 or 1")
        if not (self.timeout_s > 0 and np.isfinite(self.timeout_s)):
            raise DriverError(
                f"IndyConfig.timeout_s: got {self.timeout_s!r}; allowed: a finite value > 0 [s]"
            )
        if not 0 < self.vel_ratio <= 1:
            raise DriverError(f"IndyConfig.vel_ratio: got {self.vel_ratio!r}; allowed: (0, 1]")
        if not self.acc_ratio > 0:
            raise DriverError(f"IndyConfig.acc_ratio: got {self.acc_ratio!r}; allowed: > 0")


def parse_address(address: str) -> tuple[str, int | None]:
    """Split ``host`` or ``host:port`` into (host, port or None)."""
    host, sep, port = address.strip().rpartition(":")
    if not sep:
        host, port = port, ""
    if not host or (sep and not (port.isdigit() and 0 < int(port) < 65536)):
        raise DriverError(
            f"robot address: got {address!r}; allowed: 'HOST' (standard IndyDCP3 ports) or 'HOST:PORT'"
        )
    return host, int(port) if port else None


def _import_neuromeka() -> tuple[Any, Any, Any]:
    """(grpc, neuromeka, neuromeka.proto), or :class:`DriverNotInstalled` with the install command."""
    try:
        import grpc
        import neuromeka
        import neuromeka.proto as proto
    except ImportError as e:
        raise DriverNotInstalled(f"the Indy driver needs neuromeka and grpcio ({e}); {INSTALL_HINT}") from e
    return grpc, neuromeka, proto


def _deadline_interceptor(grpc: Any, timeout_s: float) -> Any:
    """A unary-unary client interceptor that gives every call without a deadline ``timeout_s``."""

    class _Details(grpc.ClientCallDetails):  # type: ignore[misc]
        def __init__(self, details: Any) -> None:
            self.method, self.metadata = details.method, details.metadata
            self.credentials, self.timeout = details.credentials, timeout_s
            self.wait_for_ready = getattr(details, "wait_for_ready", None)
            self.compression = getattr(details, "compression", None)

    class _Deadline(grpc.UnaryUnaryClientInterceptor):  # type: ignore[misc]
        def intercept_unary_unary(self, continuation: Any, details: Any, request: Any) -> Any:
            if details.timeout is None:
                details = _Details(details)
            return continuation(details, request)

    return _Deadline()


class IndyDriver:
    """A :class:`~toolaware_core.drivers.base.RobotDriver` for an Indy7 under IndyDCP3.

    Use :meth:`connect` (checks the robot's state and starts joint teleoperation), then
    :meth:`read_state` / :meth:`send_target` at the control rate, :meth:`hold` on a fault and
    :meth:`close` (stops the motion and teleoperation) at the end; or use it as a context manager.

    Args:
        config: address, deadline and teleop ratios.
        clock: the clock of :attr:`JointState.stamp` [s] (the loop's clock; default monotonic).

    Raises:
        DriverNotInstalled: neuromeka / grpcio are missing.
    """

    def __init__(self, config: IndyConfig, *, clock: Callable[[], float] = time.monotonic) -> None:
        self.cfg = config
        self.clock = clock
        grpc, neuromeka, proto = _import_neuromeka()
        self._grpc, self._proto = grpc, proto
        host, port = parse_address(config.address)
        i = config.index
        self.addresses = {
            "control": f"{host}:{port or CONTROL_PORTS[i]}",
            "rtde": f"{host}:{port or RTDE_PORTS[i]}",
        }
        # The vendor client builds its channels lazily (nothing connects yet); the two this driver
        # uses are replaced by the same insecure channels with a deadline on every call.
        client = neuromeka.IndyDCP3(robot_ip=host, index=i)
        interceptor = _deadline_interceptor(grpc, config.timeout_s)
        for name, stub in (("control", proto.ControlStub), ("rtde", proto.RTDataExchangeStub)):
            getattr(client, f"{name}_channel").close()
            channel = grpc.intercept_channel(grpc.insecure_channel(self.addresses[name]), interceptor)
            setattr(client, f"{name}_channel", channel)
            setattr(client, name, stub(channel))
        self.client = client
        self.teleop = False
        self.last_target: np.ndarray | None = None
        """(nq,) last target sent [rad], or None."""

    # ------------------------------------------------------------------ lifecycle
    @classmethod
    def open(cls, config: IndyConfig, *, clock: Callable[[], float] = time.monotonic) -> IndyDriver:
        """Build and :meth:`connect` a driver."""
        drv = cls(config, clock=clock)
        drv.connect()
        return drv

    def connect(self, *, stream: bool = True) -> JointState:
        """Check that the robot answers and is ready, then (``stream``) start joint teleoperation.

        ``stream=False`` only reads (a dry run): the robot's motion mode is left as it is.

        Returns:
            the measured joint state.

        Raises:
            RobotConnectionError, RobotTimeoutError: the controller cannot be reached in time.
            RobotFaultError: the robot is in an error state, or refuses teleoperation.
        """
        state = self.read_state()
        if stream and not self.teleop:
            method = self._proto.control_msgs.TELE_JOINT_ABSOLUTE
            resp = self._call("StartTeleOp", lambda: self.client.start_teleop(method=method))
            self._check_response("StartTeleOp", resp)
            self.teleop = True
        return state

    def close(self) -> None:
        """Stop the motion (category 2, smooth), leave teleoperation and close the channels.

        Errors while stopping are not raised (the connection may already be gone); the channels are
        closed in every case.
        """
        try:
            if self.teleop:
                self.stop()
        except DriverError:
            pass
        finally:
            self.teleop = False
            self.client.control_channel.close()
            self.client.rtde_channel.close()

    def __enter__(self) -> IndyDriver:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ RobotDriver
    def read_state(self) -> JointState:
        """Measured joints from ``GetControlData`` (stamp: :attr:`clock` when the answer arrived).

        Raises:
            RobotFaultError: the robot reports an error state, or not ``nq`` joints.
        """
        data = self._call("GetControlData", self.client.get_robot_data)
        stamp = self.clock()
        self._check_state(data)
        q, dq = np.asarray(data.get("q", ()), float), np.asarray(data.get("qdot", ()), float)
        if q.shape != (self.cfg.nq,) or dq.shape != (self.cfg.nq,):
            raise RobotFaultError(
                f"Indy at {self.addresses['rtde']}: GetControlData gave {q.size} joint positions and"
                f" {dq.size} speeds; allowed: {self.cfg.nq} of each (IndyConfig.nq)"
            )
        return JointState(np.deg2rad(q), np.deg2rad(dq), stamp)

    def send_target(self, q_des: np.ndarray) -> None:
        """Stream one absolute joint target (nq,) [rad] (``MoveTeleJ``, TELE_JOINT_ABSOLUTE).

        Raises:
            DriverError: ``q_des`` has the wrong shape or is not finite, or teleoperation was not
                started (:meth:`connect`).
            RobotConnectionError, RobotTimeoutError, RobotFaultError: as :meth:`read_state`.
        """
        q = np.asarray(q_des, float)
        if q.shape != (self.cfg.nq,) or not np.all(np.isfinite(q)):
            raise DriverError(f"send_target: got {q!r}; allowed: ({self.cfg.nq},) finite joint angles [rad]")
        if not self.teleop:
            raise DriverError("send_target: teleoperation is not started; call connect() first")
        jpos = np.rad2deg(q).tolist()
        resp = self._call(
            "MoveTeleJ",
            lambda: self.client.movetelej_abs(
                jpos, vel_ratio=self.cfg.vel_ratio, acc_ratio=self.cfg.acc_ratio
            ),
        )
        self._check_response("MoveTeleJ", resp)
        self.last_target = q.copy()

    def hold(self) -> None:
        """Target = measured position (one ``MoveTeleJ``); in an error state, ``StopMotion`` instead.

        In a dry run (teleoperation not started) nothing is sent.
        """
        if not self.teleop:
            return
        try:
            q = self.read_state().q
        except RobotFaultError:  # the robot refuses targets now: ask it to stop (category 2)
            from neuromeka import StopCategory

            resp = self._call("StopMotion", lambda: self.client.stop_motion(StopCategory.CAT2))
            self._check_response("StopMotion", resp)
            return
        self.send_target(q)

    def stop(self) -> None:
        """Stop the motion (``StopMotion`` category 2: smooth) and leave teleoperation."""
        from neuromeka import StopCategory

        self._check_response(
            "StopMotion", self._call("StopMotion", lambda: self.client.stop_motion(StopCategory.CAT2))
        )
        self._check_response("StopTeleOp", self._call("StopTeleOp", self.client.stop_teleop))
        self.teleop = False

    # ------------------------------------------------------------------ helpers
    def _call(self, rpc: str, fn: Callable[[], dict[str, Any]]) -> dict[str, Any]:
        """Run one client call, mapping gRPC failures to driver errors that name the RPC and address."""
        grpc = self._grpc
        addr = self.addresses["rtde" if rpc.startswith("Get") else "control"]
        try:
            return fn()
        except grpc.RpcError as e:
            code = e.code() if hasattr(e, "code") else None
            details = e.details() if hasattr(e, "details") else str(e)
            name = getattr(code, "name", str(code))
            if code == grpc.StatusCode.DEADLINE_EXCEEDED:
                raise RobotTimeoutError(
                    f"Indy at {addr}: {rpc} got no answer within {self.cfg.timeout_s * 1e3:.0f} ms"
                    " (IndyConfig.timeout_s); check the network load or raise the deadline"
                ) from None
            if code in (grpc.StatusCode.UNAVAILABLE, grpc.StatusCode.CANCELLED):
                raise RobotConnectionError(
                    f"Indy at {addr}: {rpc} failed, connection refused or lost ({name}: {details});"
                    " check that the controller is on and reachable at that address"
                ) from None
            raise RobotFaultError(f"Indy at {addr}: {rpc} failed ({name}: {details})") from None

    def _check_response(self, rpc: str, resp: dict[str, Any]) -> None:
        """A ``Response`` with a non-zero code is a refusal."""
        code = int(resp.get("code", 0) or 0)
        if code != 0:
            raise RobotFaultError(
                f"Indy at {self.addresses['control']}: {rpc} refused (code {code}: {resp.get('msg', '')!r})"
            )

    def _check_state(self, data: dict[str, Any]) -> None:
        """Raise :class:`RobotFaultError` unless ``op_state`` is one of :data:`READY_STATES`."""
        op = int(data.get("op_state", 0))
        names = self._proto.common_msgs.OpState
        name = names.Name(op) if op in names.values() else str(op)
        if name not in READY_STATES:
            raise RobotFaultError(
                f"Indy at {self.addresses['rtde']}: robot state {name}; allowed for streaming: {', '.join(READY_STATES)}"
                " (clear the fault on the teach pendant, then reconnect)"
            )
