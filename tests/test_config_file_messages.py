"""A refused config file is named the same way whatever is wrong, and says where it came from.

Before, a config file given by ``EPS_RT_CONFIG`` was refused as "config file '/x.toml' not
found" without naming the variable (a bench engineer whose unit file sets it looks for a
``--config`` that nobody gave), and the key checks wrote the path bare ("config file x.toml:
unknown key") where the file checks quote it ("config file 'x.toml': Is a directory").
"""

from __future__ import annotations

from pathlib import Path

import pytest

from eps_rt.config import load_config
from eps_rt.errors import ConfigError


def _refusal(**kwargs) -> str:
    with pytest.raises(ConfigError) as error:
        load_config(**kwargs)
    return str(error.value)


def test_a_file_from_eps_rt_config_names_the_variable(tmp_path: Path) -> None:
    missing = tmp_path / "none.toml"
    assert _refusal(env={"EPS_RT_CONFIG": str(missing)}) == (
        f"config file (EPS_RT_CONFIG) '{missing}' not found")
    bad = tmp_path / "bad.toml"
    bad.write_text("[service]\nspeed = 3\n")
    assert _refusal(env={"EPS_RT_CONFIG": str(bad)}) == (
        f"config file (EPS_RT_CONFIG) '{bad}': unknown key 'service.speed'")
    # --config given: the file is the flag's, the variable is not in play
    assert _refusal(file=str(missing), env={"EPS_RT_CONFIG": str(bad)}) == (
        f"config file '{missing}' not found")


@pytest.mark.parametrize(("text", "tail"), [
    ("speed = 3\n", "top-level key 'speed' must be a [section] table"),
    ("[service]\nspeed = 3\n", "unknown key 'service.speed'"),
    ("[bus]\nspeed = 3\n", "unknown key 'bus.speed' (bus keys: interface, channel, bitrate, fd)"),
])
def test_every_refusal_of_a_config_file_quotes_its_path(tmp_path: Path, text: str,
                                                        tail: str) -> None:
    path = tmp_path / "bench.toml"
    path.write_text(text)
    assert _refusal(file=str(path), env={}) == f"config file '{path}': {tail}"
    assert _refusal(file=str(tmp_path), env={}) == f"config file '{tmp_path}': Is a directory"


def test_a_bad_value_of_a_file_from_eps_rt_config_names_the_variable(tmp_path: Path) -> None:
    """The value checks named the file bare, '(from file /x.toml)', for a file nobody gave
    as --config: the variable is named there too (and in the value's source, which eps-rt
    bench and demo print); with --config the refusal is as before."""
    bad = tmp_path / "bad.toml"
    bad.write_text("[service]\nrate_hz = 'abc'\n")
    assert _refusal(env={"EPS_RT_CONFIG": str(bad)}) == (
        f"service.rate_hz = 'abc' (from file {bad} (EPS_RT_CONFIG)): not a number")
    assert _refusal(file=str(bad), env={}) == (
        f"service.rate_hz = 'abc' (from file {bad}): not a number")
    bus = tmp_path / "bus.toml"
    bus.write_text("[bus]\nbitrate = 'x'\n")
    assert _refusal(env={"EPS_RT_CONFIG": str(bus)}) == (
        f"bus.bitrate = 'x' (from file {bus} (EPS_RT_CONFIG)): must be a positive integer "
        f"[bit/s]")
    good = tmp_path / "good.toml"
    good.write_text("[service]\nrate_hz = 500.0\n")
    assert load_config(env={"EPS_RT_CONFIG": str(good)}).sources["service.rate_hz"] == (
        f"file {good} (EPS_RT_CONFIG)")
    assert load_config(file=str(good), env={}).sources["service.rate_hz"] == f"file {good}"
