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
