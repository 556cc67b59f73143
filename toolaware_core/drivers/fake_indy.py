"""A fake Indy7 controller that speaks the real IndyDCP3 protocol, for tests and dry runs.

A ``grpc.server`` on loopback serves the ``Control`` and ``RTDataExchange`` services generated in
Neuromeka's package (``neuromeka.proto``), so :class:`~toolaware_core.drivers.indy.IndyDriver` runs the
vendor client end to end against it. It implements what the driver uses (``GetControlData``,
``StartTeleOp``, ``MoveTeleJ``, ``StopTeleOp``, ``StopMotion``); every other RPC answers
UNIMPLEMENTED, as the generated servicer does. The arm is an ideal position servo: a target
becomes the measured position at once.

Faults to inject: :meth:`FakeIndyController.set_state` (e.g. ``"OP_COLLISION"``: the robot error
state), :meth:`reject_moves` (commands refused with a non-zero code), :attr:`delay_s` (every answer
late: a timeout), :meth:`stop` (the connection drops, mid-stream if the driver is streaming).

Run one by hand: ``python -m toolaware_core.drivers.fake_indy --port 50051`` (prints its address).
"""

from __future__ import annotations

import argparse
import functools
import threading
from concurrent import futures
from typing import Any

import numpy as np

from toolaware_core.drivers.indy import _import_neuromeka

HOME_DEG = (0.0, 0.0, -90.0, 0.0, -90.0, 0.0)
"""Indy7 home configuration [deg]."""


class FakeIndyController:
    """IndyDCP3 ``Control`` and ``RTDataExchange`` services on ``host:port`` (port 0: a free one).

    Attributes:
        q_deg: (6,) measured joint positions [deg].
        op_state: operation state name (``common_msgs.OpState``), ``OP_IDLE`` at start.
        moves: every ``MoveTeleJ`` target received, (6,) [deg] each, in order.
        calls: every RPC name received, in order.
        delay_s: every answer waits this long first [s] (0: none).
    """

    def __init__(
        self, q_deg: tuple[float, ...] = HOME_DEG, *, host: str = "127.0.0.1", port: int = 0
    ) -> None:
        grpc, _, proto = _import_neuromeka()
        self._proto = proto
        self.q_deg = np.array(q_deg, float)
        self.op_state = "OP_IDLE"
        self.moves: list[np.ndarray] = []
        self.calls: list[str] = []
        self.delay_s = 0.0
        self._reject: str | None = None
        self._lock = threading.Lock()
        self._released = threading.Event()  # set on stop: late answers stop waiting
        self._server = grpc.server(futures.ThreadPoolExecutor(max_workers=4))
        control, rtde = _servicers()
        proto.add_ControlServicer_to_server(control(self), self._server)
        proto.add_RTDataExchangeServicer_to_server(rtde(self), self._server)
        self.port = self._server.add_insecure_port(f"{host}:{port}")
        if self.port == 0:
            raise OSError(f"fake Indy controller: cannot bind {host}:{port}")
        self.address = f"{host}:{self.port}"
        """``host:port`` to give the driver (every service on this one port)."""

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> FakeIndyController:
        """Start serving; returns self."""
        self._server.start()
        return self

    def stop(self) -> None:
        """Drop every connection at once (no grace): the driver's next call fails."""
        self._released.set()
        self._server.stop(grace=None).wait()

    def __enter__(self) -> FakeIndyController:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # ------------------------------------------------------------------ faults
    def set_state(self, op_state: str) -> None:
        """Set the operation state, e.g. ``OP_COLLISION`` or ``OP_VIOLATE`` (robot errors)."""
        if op_state not in self._proto.common_msgs.OpState.keys():
            raise ValueError(
                f"op_state: got {op_state!r}; allowed: {list(self._proto.common_msgs.OpState.keys())}"
            )
        self.op_state = op_state

    def reject_moves(self, message: str | None) -> None:
        """Refuse ``MoveTeleJ`` / ``StartTeleOp`` with code 1 and this message (None: accept again)."""
        self._reject = message

    # ------------------------------------------------------------------ service side
    def _enter(self, name: str) -> None:
        with self._lock:
            self.calls.append(name)
        if self.delay_s > 0:
            self._released.wait(self.delay_s)

    def _response(self, ok: bool = True) -> Any:
        cm = self._proto.common_msgs
        return cm.Response(code=0, msg="") if ok else cm.Response(code=1, msg=self._reject or "refused")


@functools.cache
def _servicers() -> tuple[type, type]:
    """The two servicer classes, subclassing the generated ones (built on first use)."""
    _, _, proto = _import_neuromeka()

    class Control(proto.ControlServicer):  # type: ignore[misc, name-defined]
        def __init__(self, fake: FakeIndyController) -> None:
            self.fake = fake

        def StartTeleOp(self, request: Any, context: Any) -> Any:  # noqa: N802 (gRPC method names)
            self.fake._enter("StartTeleOp")
            if self.fake._reject is not None:
                return self.fake._response(False)
            if self.fake.op_state in ("OP_IDLE", "TELE_OP"):
                self.fake.op_state = "TELE_OP"
            return self.fake._response()

        def StopTeleOp(self, request: Any, context: Any) -> Any:  # noqa: N802
            self.fake._enter("StopTeleOp")
            if self.fake.op_state == "TELE_OP":
                self.fake.op_state = "OP_IDLE"
            return self.fake._response()

        def StopMotion(self, request: Any, context: Any) -> Any:  # noqa: N802
            self.fake._enter("StopMotion")
            return self.fake._response()

        def MoveTeleJ(self, request: Any, context: Any) -> Any:  # noqa: N802
            fake = self.fake
            fake._enter("MoveTeleJ")
            if fake._reject is not None or fake.op_state != "TELE_OP":
                if fake._reject is None:
                    return fake._proto.common_msgs.Response(code=2, msg=f"not in teleop ({fake.op_state})")
                return fake._response(False)
            q = np.array(request.jpos, float)
            if q.shape != fake.q_deg.shape:
                return fake._proto.common_msgs.Response(code=3, msg=f"jpos needs {fake.q_deg.size} values")
            with fake._lock:
                fake.moves.append(q)
                fake.q_deg = q.copy()
            return fake._response()

    class Rtde(proto.RTDataExchangeServicer):  # type: ignore[misc, name-defined]
        def __init__(self, fake: FakeIndyController) -> None:
            self.fake = fake

        def GetControlData(self, request: Any, context: Any) -> Any:  # noqa: N802
            fake = self.fake
            fake._enter("GetControlData")
            cm, rm = fake._proto.common_msgs, fake._proto.rtde_msgs
            with fake._lock:
                q = fake.q_deg.tolist()
            return rm.ControlData(
                op_state=cm.OpState.Value(fake.op_state),
                is_robot_connected=True,
                q=q,
                qdot=[0.0] * len(q),
                response=cm.Response(code=0, msg=""),
            )

    return Control, Rtde


def main(argv: list[str] | None = None) -> None:
    """Serve a fake controller until interrupted (prints ``host:port`` first)."""
    ap = argparse.ArgumentParser(
        description="fake IndyDCP3 controller (Control + RTDataExchange) on loopback"
    )
    ap.add_argument("--host", default="127.0.0.1")
    ap.add_argument("--port", type=int, default=0, help="0: a free port")
    args = ap.parse_args(argv)
    fake = FakeIndyController(host=args.host, port=args.port).start()
    print(fake.address, flush=True)
    try:
        threading.Event().wait()
    except KeyboardInterrupt:
        fake.stop()


if __name__ == "__main__":
    main()
