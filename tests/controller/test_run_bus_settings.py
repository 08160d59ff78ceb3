"""`sra-controller run`'s bus: the file, then CAN_* variables, then -i/-c/-b (DESIGN.md)."""

from __future__ import annotations

import argparse
import dataclasses

import pytest

from controller.cli_run import bus_settings
from controller.config import BusConfig, ConfigError, load_config

CONFIG = dataclasses.replace(
    load_config(), bus=BusConfig(interface="socketcan", channel="vcan0", bitrate=1_000_000)
)


def args(**flags: object) -> argparse.Namespace:
    return argparse.Namespace(**{"interface": None, "channel": None, "bitrate": None, **flags})


def test_the_file_when_nothing_overrides_it() -> None:
    assert bus_settings(CONFIG, args(), {}) == {
        "interface": "socketcan", "channel": "vcan0", "bitrate": 1_000_000,
    }


def test_variables_override_the_file_and_flags_override_the_variables() -> None:
    env = {"CAN_INTERFACE": "remote", "CAN_CHANNEL": "ws://127.0.0.1:5/", "CAN_BITRATE": "500000"}
    assert bus_settings(CONFIG, args(), env) == {
        "interface": "remote", "channel": "ws://127.0.0.1:5/", "bitrate": 500_000,
    }
    assert bus_settings(CONFIG, args(interface="virtual", channel="x"), env) == {
        "interface": "virtual", "channel": "x", "bitrate": 500_000,
    }


def test_a_setting_left_to_python_can_is_not_passed() -> None:
    config = dataclasses.replace(CONFIG, bus=BusConfig(None, None, None))
    assert bus_settings(config, args(), {}) == {}


def test_a_bad_bitrate_variable_is_named() -> None:
    with pytest.raises(ConfigError, match="bitrate: expected an integer, got 'fast'"):
        bus_settings(CONFIG, args(), {"CAN_BITRATE": "fast"})
