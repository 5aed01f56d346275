"""One vocabulary of errors: ErrorCode on the wire, DriverError codes, exception kinds."""

from __future__ import annotations

import json

import pytest

from drivers.bus import messages as protocol
from drivers.bus.session import BusConfig, BusConfigError, BusError
from drivers.interfaces import DriverError
from drivers.nav2.config import Nav2ConfigError
from drivers.nav2.messages import CdrError
from drivers.realsense.config import RealSenseConfigError
from drivers.sim.config import SCENE_NAMES, WorldConfigError
from drivers.sim.scene import SCENE_BUILDERS
from drivers.ur.config import URConfigError
from drivers.ur.driver import URConnectionError
from mmpa_bt.errors import ConfigurationError, DriverFault, MmpaError
from mmpa_bt.reasons import ErrorCode, Reason


def test_error_replies_are_byte_identical_to_plain_strings():
    for code in ErrorCode:
        assert protocol.encode_error(code, "m") == protocol.encode_error(code.value, "m")
        assert json.dumps({"c": code}) == json.dumps({"c": code.value})
    with pytest.raises(DriverError) as e:
        protocol.decode_reply(protocol.encode_error(ErrorCode.NAV_FAILED, "no path"))
    assert e.value.code == "NAV_FAILED" == ErrorCode.NAV_FAILED


def test_driver_error_codes_compare_and_format_as_strings():
    err = DriverError(ErrorCode.TIMEOUT, "no reply")
    assert err.code == "TIMEOUT" and str(err) == "TIMEOUT: no reply" and f"{err.code}" == "TIMEOUT"
    assert Reason(ErrorCode.EXECUTION_FAULT) is Reason.EXECUTION_FAULT
    assert isinstance(err, DriverFault) and isinstance(err, MmpaError)


@pytest.mark.parametrize("cls, kind, legacy", [
    (URConfigError, ConfigurationError, ValueError),
    (RealSenseConfigError, ConfigurationError, ValueError),
    (Nav2ConfigError, ConfigurationError, ValueError),
    (WorldConfigError, ConfigurationError, ValueError),
    (BusConfigError, ConfigurationError, ValueError),
    (protocol.ProtocolError, DriverFault, ValueError),
    (CdrError, DriverFault, ValueError),
    (BusError, DriverFault, RuntimeError),
    (URConnectionError, DriverFault, RuntimeError),
])
def test_exceptions_have_a_kind_and_keep_their_old_base(cls, kind, legacy):
    assert issubclass(cls, kind) and issubclass(cls, legacy) and issubclass(cls, MmpaError)


def test_a_missing_zenoh_file_is_a_configuration_error(tmp_path):
    with pytest.raises(BusConfigError, match="no such file"):
        BusConfig.from_file(tmp_path / "absent.json5")


def test_every_scene_name_has_a_builder():
    assert set(SCENE_BUILDERS) == set(SCENE_NAMES)
