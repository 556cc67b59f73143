"""IndyDriver runs Neuromeka's client end to end against the fake IndyDCP3 controller, faults included."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("grpc", reason="the Indy driver needs grpcio: pip install 'toolaware[indy]'")
pytest.importorskip("neuromeka", reason="the Indy driver needs neuromeka: pip install 'toolaware[indy]'")

from toolaware_core.drivers import RobotDriver  # noqa: E402
from toolaware_core.drivers.errors import (  # noqa: E402
    DriverError,
    RobotConnectionError,
    RobotFaultError,
    RobotTimeoutError,
)
from toolaware_core.drivers.fake_indy import HOME_DEG, FakeIndyController  # noqa: E402
from toolaware_core.drivers.indy import IndyConfig, IndyDriver, parse_address  # noqa: E402


@pytest.fixture
def fake():
    f = FakeIndyController().start()
    yield f
    f.stop()


def _driver(fake: FakeIndyController, timeout_s: float = 1.0) -> IndyDriver:
    return IndyDriver(IndyConfig(fake.address, timeout_s=timeout_s))


def test_connect_read_stream_hold_stop(fake: FakeIndyController) -> None:
    drv = _driver(fake)
    assert isinstance(drv, RobotDriver)
    s = drv.connect()
    np.testing.assert_allclose(s.q, np.deg2rad(HOME_DEG))
    assert fake.op_state == "TELE_OP" and fake.calls[:2] == ["GetControlData", "StartTeleOp"]
    for k in range(5):  # a short stream of absolute joint targets
        drv.send_target(s.q + 0.01 * (k + 1))
    assert len(fake.moves) == 5
    np.testing.assert_allclose(fake.moves[-1], np.rad2deg(s.q + 0.05))  # degrees on the wire
    np.testing.assert_allclose(drv.read_state().q, s.q + 0.05)
    drv.hold()  # target = measured
    np.testing.assert_allclose(fake.moves[-1], fake.moves[-2])
    drv.close()
    assert fake.calls[-2:] == ["StopMotion", "StopTeleOp"] and fake.op_state == "OP_IDLE"


def test_dry_connect_sends_nothing(fake: FakeIndyController) -> None:
    drv = _driver(fake)
    drv.connect(stream=False)
    drv.hold()
    with pytest.raises(DriverError, match="connect"):
        drv.send_target(np.zeros(6))
    drv.close()
    assert fake.calls == ["GetControlData"] and not fake.moves


def test_bad_target_is_refused_before_the_wire(fake: FakeIndyController) -> None:
    drv = _driver(fake)
    drv.connect()
    with pytest.raises(DriverError, match=r"\(6,\) finite"):
        drv.send_target(np.full(6, np.nan))
    with pytest.raises(DriverError, match=r"\(6,\) finite"):
        drv.send_target(np.zeros(5))
    assert not fake.moves
    drv.close()


def test_connection_dropped_mid_stream(fake: FakeIndyController) -> None:
    drv = _driver(fake)
    q = drv.connect().q
    drv.send_target(q)
    fake.stop()  # the controller goes away between two ticks
    with pytest.raises(RobotConnectionError, match="MoveTeleJ failed, connection refused or lost"):
        drv.send_target(q)
    with pytest.raises(RobotConnectionError, match="GetControlData"):
        drv.hold()
    drv.close()  # does not raise with the connection gone


def test_nothing_listening() -> None:
    import socket

    with socket.socket() as sock:  # a free port, closed again: nothing listens there
        sock.bind(("127.0.0.1", 0))
        addr = f"127.0.0.1:{sock.getsockname()[1]}"
    with pytest.raises(RobotConnectionError, match=addr):
        IndyDriver(IndyConfig(addr, timeout_s=1.0)).connect()


@pytest.mark.parametrize("state", ["OP_COLLISION", "OP_VIOLATE", "OP_STOP_AND_OFF", "OP_TEACHING"])
def test_robot_error_state(fake: FakeIndyController, state: str) -> None:
    drv = _driver(fake)
    drv.connect()
    fake.set_state(state)
    with pytest.raises(RobotFaultError, match=f"robot state {state}; allowed for streaming"):
        drv.read_state()
    drv.close()


def test_refuses_to_start_in_error_state(fake: FakeIndyController) -> None:
    fake.set_state("OP_COLLISION")
    with pytest.raises(RobotFaultError, match="OP_COLLISION"):
        _driver(fake).connect()
    assert "StartTeleOp" not in fake.calls


def test_refused_command(fake: FakeIndyController) -> None:
    drv = _driver(fake)
    drv.connect()
    fake.reject_moves("joint limit")
    with pytest.raises(RobotFaultError, match="MoveTeleJ refused .code 1: 'joint limit'"):
        drv.send_target(np.zeros(6))
    drv.close()


def test_late_answer_is_a_timeout(fake: FakeIndyController) -> None:
    drv = _driver(fake, timeout_s=0.05)
    drv.connect()
    fake.delay_s = 30.0  # released when the fixture stops the server
    with pytest.raises(RobotTimeoutError, match="GetControlData got no answer within 50 ms"):
        drv.read_state()
    with pytest.raises(RobotTimeoutError, match="MoveTeleJ"):
        drv.send_target(np.zeros(6))


@pytest.mark.parametrize(
    "address, expected", [("10.0.0.2", ("10.0.0.2", None)), ("127.0.0.1:5000", ("127.0.0.1", 5000))]
)
def test_parse_address(address: str, expected: tuple[str, int | None]) -> None:
    assert parse_address(address) == expected


@pytest.mark.parametrize("address", ["", ":80", "host:", "host:99999", "host:abc"])
def test_bad_address(address: str) -> None:
    with pytest.raises(DriverError, match="allowed: 'HOST'"):
        IndyConfig(address)


def test_config_checks() -> None:
    with pytest.raises(DriverError, match="timeout_s"):
        IndyConfig("h", timeout_s=0)
    with pytest.raises(DriverError, match="index"):
        IndyConfig("h", index=2)
