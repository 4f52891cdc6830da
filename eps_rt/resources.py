"""Where the shipped data lives: the DBC and the controller artifacts.

Both are package data, so they work from an installed wheel and from a checkout alike.
The runtime only reads the artifact files of ``controllers``; it imports none of its code.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path


def dbc_path() -> Path:
    """Path of the CAN contract ``eps.dbc`` (``dbc/eps.dbc`` in the repository)."""
    return Path(__file__).resolve().parent / "data" / "eps.dbc"


def artifacts_dir() -> Path:
    """Directory of the committed controller artifacts (``controllers/artifacts/``).

    Located without importing the ``controllers`` package (which pulls in python-control).
    """
    spec = importlib.util.find_spec("controllers")
    if spec is not None and spec.submodule_search_locations:
        return Path(next(iter(spec.submodule_search_locations))) / "artifacts"
    return Path(__file__).resolve().parent.parent / "controllers" / "artifacts"


DEFAULT_CONTROLLER = "default"
"""The controller name that stands for the one ``controllers/artifacts/DEFAULT`` names."""


def default_controller_name() -> str:
    """Name of the product's default controller artifact, from ``controllers/artifacts/DEFAULT``.

    The design toolchain writes that file (``eps-design build``): the friction-compensated
    controller only where it measured better than the pure LTI one.
    """
    from eps_rt.errors import ArtifactError

    path = artifacts_dir() / "DEFAULT"
    try:
        name = path.read_text(encoding="utf-8").strip()
    except OSError as error:
        raise ArtifactError(f"cannot read the default controller's name from {path}: "
                            f"{error.strerror or error}") from None
    if not name or "/" in name or name == DEFAULT_CONTROLLER:
        raise ArtifactError(f"{path} must hold one artifact name, not {name!r}")
    return name
