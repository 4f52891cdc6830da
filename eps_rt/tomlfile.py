"""One reader for every TOML file the tools take (config, parameter set, design, scenario).

Each refusal is one line naming the kind of file, the path and the cause, raised as the
caller's error class, so `eps-rt run`, `eps-sim` and `eps-design` word it alike.
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any

from eps_rt.errors import SPECIAL_FILE, EpsRtError, is_special_file

UTF8_BOM = b"\xef\xbb\xbf"
"""Byte-order mark some editors put in front of UTF-8 text; skipped before parsing."""


def load_toml(path: str | Path, what: str, error: type[EpsRtError]) -> dict[str, Any]:
    """The parsed TOML document of ``path``.

    Parameters
    ----------
    path : str or Path
        The file.
    what : str
        What the file is, for the message: ``"config file"``, ``"parameter file"``, ...
    error : type of EpsRtError
        Raised (one line) when the file is missing, unreadable, not UTF-8 or not TOML.
        A leading UTF-8 byte-order mark is skipped.
    """
    skipped = 0
    if is_special_file(path):
        raise error(f"{what} '{path}': {SPECIAL_FILE}")
    try:
        with open(path, "rb") as handle:
            data = handle.read()
        # a UTF-8 byte-order mark (Windows editors save one) is not TOML: tomllib calls it an
        # "Invalid statement (at line 1, column 1)"; the text after it is the document
        skipped = len(UTF8_BOM) if data.startswith(UTF8_BOM) else 0
        return tomllib.loads(data[skipped:].decode("utf-8"))
    except FileNotFoundError:
        raise error(f"{what} '{path}' not found") from None
    except tomllib.TOMLDecodeError as cause:
        raise error(f"{what} '{path}': not valid TOML ({cause})") from None
    except UnicodeDecodeError as cause:
        raise error(f"{what} '{path}': not UTF-8 text, so not TOML (byte {cause.start + skipped}: "
                    f"{cause.reason})") from None
    except OSError as cause:                       # a directory, no permission, ...
        raise error(f"{what} '{path}': {cause.strerror}") from None
