"""python-can's ``CAN_CONFIG`` variable (a JSON object of bus settings) in every bus command.

Before, a bitrate from CAN_CONFIG was refused as coming "from None", and a CAN_CONFIG that is
not JSON was reported as python-can's JSON error "from -i/--interface", blaming a flag the
user had given right.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest


def _print_config(can_config: str | None, *flags: str) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if not k.startswith("CAN_")}
    if can_config is not None:
        env["CAN_CONFIG"] = can_config
    return subprocess.run([sys.executable, "-m", "eps_rt.cli", "run", "--print-config", *flags],
                          capture_output=True, text=True, timeout=60, env=env)


@pytest.mark.parametrize(("value", "reason"), [
    ("{not json", "CAN_CONFIG is not JSON (Expecting property name enclosed in double quotes: "
                  "line 1 column 2 (char 1))"),
    ("", "CAN_CONFIG is not JSON (Expecting value: line 1 column 1 (char 0))"),
    ("[1]", "CAN_CONFIG is not a JSON object: '[1]'"),
])
def test_a_can_config_that_is_no_json_object_is_refused_as_such(value: str, reason: str) -> None:
    out = _print_config(value, "-i", "virtual", "-c", "x")
    assert out.returncode == 1
    assert out.stderr.strip() == f"error: cannot open the CAN bus: {reason}"


def test_a_bad_setting_from_can_config_names_can_config() -> None:
    out = _print_config('{"bitrate": "abc"}', "-i", "virtual", "-c", "x")
    assert out.returncode == 1
    assert out.stderr.strip() == ("error: cannot open the CAN bus: bitrate 'abc' from "
                                  "CAN_CONFIG: not a positive whole number of bit/s")
    # JSON's true is no bitrate either (Python's bool is an int: 'True' bit/s got through)
    out = _print_config('{"bitrate": true}', "-i", "virtual", "-c", "x")
    assert out.returncode == 1
    assert out.stderr.strip() == ("error: cannot open the CAN bus: bitrate True from "
                                  "CAN_CONFIG: not a positive whole number of bit/s")
    # nor is a fraction of a bit/s (python-can would pass the float on to the interface)
    out = _print_config('{"bitrate": 500000.5}', "-i", "virtual", "-c", "x")
    assert out.returncode == 1
    assert out.stderr.strip() == ("error: cannot open the CAN bus: bitrate 500000.5 from "
                                  "CAN_CONFIG: not a positive whole number of bit/s")
    out = _print_config('{"interface": "nosuch"}')
    assert out.returncode == 1
    assert out.stderr.strip() == ('error: cannot open the CAN bus: Unknown interface type '
                                  '"nosuch", from CAN_CONFIG')


def test_a_valid_can_config_gives_the_bus() -> None:
    out = _print_config('{"interface": "virtual", "channel": "q", "bitrate": 500000}')
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout)["bus"] == {"interface": "virtual", "channel": "q",
                                             "bitrate": 500000}
    # a flag still wins over the variable
    out = _print_config('{"interface": "virtual", "channel": "q"}', "-c", "vcan0")
    assert json.loads(out.stdout)["bus"] == {"interface": "virtual", "channel": "vcan0"}
