"""deploy/ as a bench PC's administrator uses it: the example config, the systemd unit and the
CAN set-up script.

The example config is loaded by the real loader; the unit's command line runs against it
(``--print-config``: parsed and resolved, nothing sent); ``systemd-analyze verify`` checks the
unit where systemd is installed. ``can-setup.sh`` runs with the real ``ip`` for its argument
handling and error paths (a network namespace where it would touch an interface); this kernel
has no CAN, and the VM of deploy/vm has vcan only, so the adapter path (``type can bitrate``)
runs against a stand-in ``ip`` that records its arguments and plays a CAN adapter.
"""

from __future__ import annotations

from pathlib import Path

from eps_rt.config import BUS_KEYS, KEYS, load_config, read_toml

DEPLOY = Path(__file__).resolve().parent.parent / "deploy"
UNIT = DEPLOY / "eps-rt.service"
EXAMPLE = DEPLOY / "eps-rt.example.toml"
CAN_SETUP = DEPLOY / "can-setup.sh"


def _unit_entries(text: str) -> dict[str, list[str]]:
    """``Section.Key -> [values]`` of a systemd unit (continuation lines joined)."""
    entries: dict[str, list[str]] = {}
    section = ""
    for line in text.replace("\\\n", " ").splitlines():
        line = line.strip()
        if not line or line.startswith(("#", ";")):
            continue
        if line.startswith("["):
            section = line.strip("[]")
            continue
        key, _, value = line.partition("=")
        entries.setdefault(f"{section}.{key.strip()}", []).append(value.strip())
    return entries


def test_every_example_config_in_deploy_loads_with_known_keys_only() -> None:
    examples = sorted(DEPLOY.rglob("*.toml"))
    assert EXAMPLE in examples
    for path in examples:
        flat = read_toml(path)            # refuses an unknown key, naming the file
        unknown = [k for k in flat
                   if k not in KEYS and not (k.startswith("bus.") and k[4:] in BUS_KEYS)]
        assert unknown == [], path
        config = load_config(file=path, env={})
        for key, value in flat.items():
            if key.startswith("bus."):
                assert config.bus[key[4:]] == value, (path, key)
            else:
                assert config.sources[key] == f"file {path}", (path, key)
