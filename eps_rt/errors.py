"""Error hierarchy of eps-rt, by lifecycle phase (as python-can's can/exceptions.py).

Every error a user can cause (bad config, bad artifact, bad log, bad frame stream) is one of
these; the CLI prints ``error: <message>`` and exits non-zero, ``--debug`` shows the traceback.
"""

import sys
from pathlib import Path

SPECIAL_FILE = "a device, FIFO or socket, not a regular file"
"""The end of each reader's refusal of a path :func:`is_special_file` holds for."""


def is_special_file(path: str | Path) -> bool:
    """``path`` exists but is neither a regular file nor a folder (a FIFO, a device, a socket).

    Every reader of a user's file (config, artifact, reference CSV, log) refuses one before
    ``open()``: a FIFO would block it until something wrote to it.
    """
    where = Path(path)
    return where.exists() and not where.is_dir() and not where.is_file()


_FLOAT_MAX_INT = int(sys.float_info.max)


def beyond_float(number: object) -> str:
    """What is wrong with an integer too large for a float64 (JSON and TOML load integers of
    any size; ``math.isfinite`` and ``float()`` raise OverflowError on one), in the words of a
    refusal: ``"an integer of 401 digits, beyond the float64 range"``; ``""`` for any other
    value, so a check reads ``if beyond_float(x): raise ...``."""
    if isinstance(number, int) and abs(number) > _FLOAT_MAX_INT:
        return f"an integer of {len(str(abs(number)))} digits, beyond the float64 range"
    return ""


def shown_apart(a: float, b: float) -> tuple[str, str]:
    """``a`` and ``b`` as ``:g``, or in full (``repr``) where ``:g`` shows them equal: a
    refusal that reads "needs 40 Nm/s, above ... = 40" contradicts itself."""
    shown = f"{a:g}", f"{b:g}"
    return (repr(a), repr(b)) if shown[0] == shown[1] else shown


class EpsRtError(Exception):
    """Root of every error raised on purpose by eps_rt, bench_sim and controllers."""


class ConfigError(EpsRtError, ValueError):
    """A configuration file, flag or environment value is invalid."""


class ArtifactError(EpsRtError, ValueError):
    """A controller artifact is malformed or numerically unusable."""


class CodecError(EpsRtError, ValueError):
    """A CAN frame or signal cannot be encoded or decoded against the DBC."""


class LogError(EpsRtError):
    """An MCAP (or foreign) log cannot be read, is truncated or is not an eps-rt log."""


class BusError(EpsRtError):
    """The CAN bus could not be opened or failed while running."""


class DesignError(EpsRtError):
    """Controller synthesis, reduction or discretisation failed or missed a requirement."""


class ModelError(EpsRtError, ValueError):
    """A plant parameter set or model configuration is invalid."""
