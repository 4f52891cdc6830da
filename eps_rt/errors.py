"""Error hierarchy of eps-rt, by lifecycle phase (as python-can's can/exceptions.py).

Every error a user can cause (bad config, bad artifact, bad log, bad frame stream) is one of
these; the CLI prints ``error: <message>`` and exits non-zero, ``--debug`` shows the traceback.
"""

import re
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

LONG_DIGITS = 20
"""A number of more digits than this (2**64 has 20) is shown by its length in a refusal."""

_NUMBER_TEXT = re.compile(r"\s*[+-]?(\d[\d_]*)?(\.[\d_]*)?([eE][+-]?\d+)?\s*")


def _digits(number: int) -> int:
    """The decimal digits of ``abs(number)``, also beyond ``sys.get_int_max_str_digits()``
    (where ``str()`` raises ValueError)."""
    number = abs(number)
    count = max(1, int(number.bit_length() * 0.30102999566398120))
    while 10 ** count <= number:
        count += 1
    while count > 1 and 10 ** (count - 1) > number:
        count -= 1
    return count


def beyond_float(number: object) -> str:
    """What is wrong with an integer too large for a float64 (JSON and TOML load integers of
    any size; ``math.isfinite`` and ``float()`` raise OverflowError on one), in the words of a
    refusal: ``"an integer of 401 digits, beyond the float64 range"``; ``""`` for any other
    value, so a check reads ``if beyond_float(x): raise ...``."""
    if isinstance(number, int) and abs(number) > _FLOAT_MAX_INT:
        return f"an integer of {_digits(number)} digits, beyond the float64 range"
    return ""


def shown(value: object) -> str:
    """``repr(value)`` as a refusal echoes a user's value, with a long number by its length:
    an integer of more than :data:`LONG_DIGITS` digits is ``"an integer of 401 digits"`` (``"a
    negative integer of ..."``), its text (the environment, ``--set``, a JSON string) ``"a
    text of 401 digits"``, a number's text of as many digits ``"a text of 402 characters"``.
    Lists and dicts are shown item by item.
    A refusal stays one readable line: TOML and JSON load integers of any length, and a line
    of 400 digits hides the key and the reason in a terminal."""
    if isinstance(value, bool):
        return repr(value)
    if isinstance(value, int):
        digits = _digits(value)
        if digits <= LONG_DIGITS:
            return repr(value)
        return f"{'a negative' if value < 0 else 'an'} integer of {digits} digits"
    if isinstance(value, str):
        match = _NUMBER_TEXT.fullmatch(value)
        digits = sum(ch.isdigit() for ch in value) if match else 0
        if digits > LONG_DIGITS:
            whole = not (match[2] or match[3])                  # type: ignore[index]
            return f"a text of {digits} digits" if whole else \
                f"a text of {len(value)} characters"
        return repr(value)
    if isinstance(value, list | tuple):
        items = ", ".join(shown(item) for item in value)
        if isinstance(value, tuple):
            return f"({items}{',' if len(value) == 1 else ''})"
        return f"[{items}]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{shown(k)}: {shown(v)}" for k, v in value.items()) + "}"
    return repr(value)


def shown_apart(a: float, b: float) -> tuple[str, str]:
    """``a`` and ``b`` as ``:g``, or in full (``repr``) where ``:g`` shows them equal: a
    refusal that reads "needs 40 Nm/s, above ... = 40" contradicts itself."""
    short = f"{a:g}", f"{b:g}"
    return (repr(a), repr(b)) if short[0] == short[1] else short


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
