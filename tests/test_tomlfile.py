"""eps_rt.tomlfile: the one TOML reader of config, parameter, design and scenario files."""

from __future__ import annotations

from pathlib import Path

import pytest

from eps_rt.config import load_config
from eps_rt.errors import ConfigError
from eps_rt.tomlfile import load_toml


def test_a_utf8_byte_order_mark_in_front_is_skipped(tmp_path: Path) -> None:
    # before: a config saved by a Windows editor was "not valid TOML (Invalid statement (at
    # line 1, column 1))", with nothing to see at line 1, column 1
    path = tmp_path / "bench.toml"
    path.write_bytes(b"\xef\xbb\xbf[service]\r\nrate_hz = 500\r\n")
    assert load_toml(path, "config file", ConfigError) == {"service": {"rate_hz": 500}}
    config = load_config(file=path, env={})
    assert config["service.rate_hz"] == 500.0
    assert config.sources["service.rate_hz"] == f"file {path}"


def test_a_bad_byte_after_the_mark_is_named_by_its_place_in_the_file(tmp_path: Path) -> None:
    path = tmp_path / "bench.toml"
    path.write_bytes(b"\xef\xbb\xbf# \xff\n")
    with pytest.raises(ConfigError) as info:
        load_toml(path, "config file", ConfigError)
    assert str(info.value) == (f"config file '{path}': not UTF-8 text, so not TOML (byte 5: "
                               f"invalid start byte)")


def test_a_mark_inside_the_document_is_still_refused(tmp_path: Path) -> None:
    path = tmp_path / "bench.toml"
    path.write_bytes(b"[service]\n\xef\xbb\xbfrate_hz = 500\n")
    with pytest.raises(ConfigError, match=r"not valid TOML \(Invalid statement \(at line 2"):
        load_toml(path, "config file", ConfigError)


def test_a_fifo_or_device_is_refused_not_opened(tmp_path: Path) -> None:
    """'eps-rt run --config c.toml' with c.toml a FIFO hung in open() until killed."""
    import os

    fifo = tmp_path / "c.toml"
    os.mkfifo(fifo)
    for path in (fifo, Path("/dev/null")):
        with pytest.raises(ConfigError) as info:
            load_toml(path, "config file", ConfigError)
        assert str(info.value) == (f"config file '{path}': a device, FIFO or socket, not a "
                                   f"regular file")
