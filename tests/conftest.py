"""Shared fixtures: a private network namespace for udp_multicast across processes, and the
tests' PI controller artifact.

python-can's ``udp_multicast`` interface serves several processes, but it must never talk on
the host's network: ``netns`` creates a namespace of its own with only a multicast-capable
loopback (DESIGN.md's recipe, :class:`eps_rt.benchbus.NetNamespace`, the one ``eps-rt bench``
uses) and runs processes inside it with ``ip netns exec``. It is removed, with every process
started through it, whatever the test does.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

from eps_rt.benchbus import NetNamespace, netns_unavailable

PI_TEST = {"name": "pi_test", "dt_s": 1e-3, "A": [[1.0]], "B": [[1e-3, -1e-3, 0.0]],
           "C": [[20.0]], "D": [[2.0, -2.0, 0.0]], "design": {"method": "test PI"}}
"""The service tests' controller: a PI on e = r - y at 1 ms, u = 2 e + 20 sum(e dt) [Nm]."""

UDP_MULTICAST_CHANNEL = "239.74.163.2"
"""An IPv4 multicast group of the administratively scoped range (python-can's default too)."""


@pytest.fixture(scope="session")
def pi_test_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The :data:`PI_TEST` artifact, written once per session (do not modify the file)."""
    from eps_rt.artifact import write_artifact

    path = tmp_path_factory.mktemp("pi_test") / "pi.json"
    write_artifact(path, **PI_TEST)
    return path


@pytest.fixture(scope="session")
def pi_test_artifact(pi_test_path: Path):
    """:data:`PI_TEST` loaded (an immutable :class:`eps_rt.artifact.Artifact`)."""
    from eps_rt.artifact import load_artifact

    return load_artifact(pi_test_path)


@pytest.fixture
def netns() -> Iterator[NetNamespace]:
    """A fresh network namespace with loopback up, multicast on and 224.0.0.0/4 routed to lo.

    Skips when not root or without iproute2; a namespace that cannot be made then is an error
    of the test. Everything started through it (``netns.popen``) is stopped and the namespace
    is deleted afterwards, also when the test fails.
    """
    reason = netns_unavailable()
    if reason:
        pytest.skip(reason)
    with NetNamespace("epsrt", UDP_MULTICAST_CHANNEL) as ns:
        yield ns


@pytest.fixture
def design_with(tmp_path: Path):
    """``design_with(table, old, new)``: the shipped design file with ``old`` replaced by
    ``new`` once inside ``[table]``, written to tmp_path (for design-file error tests)."""
    from controllers.build import DEFAULT_DESIGN

    def make(table: str, old: str, new: str) -> Path:
        text = DEFAULT_DESIGN.read_text()
        i = text.index(f"[{table}]")
        j = text.find("\n[", i + 1)
        j = len(text) if j < 0 else j
        assert old in text[i:j]
        path = tmp_path / "design.toml"
        path.write_text(text[:i] + text[i:j].replace(old, new, 1) + text[j:])
        return path

    return make
