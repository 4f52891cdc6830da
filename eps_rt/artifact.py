"""Controller artifact: one discrete state-space file per controller, validated on load.

Format ``eps-rt-controller/1`` (DESIGN.md)::

    {"format": "eps-rt-controller/1", "name": str, "dt": float (s),
     "inputs": ["torque_ref_nm", "torque_nm", "rotor_velocity_radps"],
     "outputs": ["motor_torque_nm"],
     "A": n x n, "B": n x 3, "C": 1 x n, "D": 1 x 3   (lists of rows),
     "design": {...provenance...},
     "friction_compensation": {"kind": ..., ...}   (optional)}

``x[k+1] = A x[k] + B y[k]``, ``u[k] = C x[k] + D y[k]`` with ``y`` the inputs in the order
above and ``u`` the motor torque in Nm. Order 0 (a static gain) is written ``A = []``,
``B = []``, ``C = [[]]``.

Validation refuses, with a one-line `ArtifactError` naming the file and the problem: invalid
JSON, a wrong format tag, missing or unknown keys, a key given twice in one object (json.loads
would keep the last), a name with a control character or a ``/`` (it names files), input/output
names other than the above (in another order too: the loader does not reorder),
``dt`` not positive or not the loop period when one is given (relative tolerance 1e-9),
matrices that are not numeric, not rectangular or whose shapes disagree, NaN/inf anywhere (an
integer beyond the float64 range too), and an ``A`` that is unstable beyond integrators. The
eigenvalue rule, with ``z`` each eigenvalue:

- ``|z| > 1 + 1e-9`` is unstable: refused (the 1e-9 absorbs the rounding of an exact integrator);
- ``|z| >= 1 - 1e-6`` (on the unit circle, to that tolerance) is allowed only as an integrator,
  ``|z - 1| <= 1e-6``; any other pole on the unit circle, e.g. ``z = -1`` from the Tustin map of
  a continuous pole far beyond Nyquist, is refused as a marginal pole.

A double integrator (a Jordan block at z = 1, such as the zero-order-hold image of 1/s^2: more
eigenvalues at z = 1, to ``1e-6``, than independent directions of ``A - I``) is refused in any
coordinates: written exactly, as ``[[1, dt], [0, 1]]``, its eigenvalues are 1 and 1, and in other
coordinates they split by about sqrt(eps), to either side of the unit circle; the toolchain does
not produce one. A ``C`` whose sum of squares overflows a float64 is refused too: the
executor's anti-windup observer (`eps_rt.executor.observer_gain`) divides by it. (An integrator
that ``C`` does not see loads; that observer refuses it, and ``anti_windup=False`` runs it.)

A matrix is a list of rows: ``[[1.0]]``, not ``1.0``; one row ``[[d1, d2, d3]]``, not
``[d1, d2, d3]`` (MATLAB's ``jsonencode`` writes a 1x1 matrix as a number and a vector flat, and
NaN and Inf as ``null``: each is refused saying so). A number beyond the float64 range (``1e400``,
which Python's JSON reader makes inf) is refused as such.

Floats are written with ``repr`` (shortest round-trip form), so loading a written artifact gives
the same float64 numbers bit for bit; ``sha256`` is the hash of the file's bytes (logged with
every session).
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from eps_rt.errors import (
    SPECIAL_FILE,
    ArtifactError,
    beyond_float,
    is_special_file,
    shown,
    shown_apart,
)
from eps_rt.friction import make_compensator
from eps_rt.resources import DEFAULT_CONTROLLER, artifacts_dir, default_controller_name

FORMAT = "eps-rt-controller/1"
INPUTS = ("torque_ref_nm", "torque_nm", "rotor_velocity_radps")
OUTPUTS = ("motor_torque_nm",)
UNSTABLE_TOLERANCE = 1e-9
"""An eigenvalue with ``|z| > 1 + UNSTABLE_TOLERANCE`` is unstable."""
INTEGRATOR_TOLERANCE = 1e-6
"""Eigenvalues with ``|z| >= 1 - INTEGRATOR_TOLERANCE`` must lie within this of z = 1."""
DT_RELATIVE_TOLERANCE = 1e-9
_REQUIRED = ("format", "name", "dt", "inputs", "outputs", "A", "B", "C", "D", "design")
_OPTIONAL = ("friction_compensation",)


@dataclass(frozen=True, eq=False)
class Artifact:
    """A validated controller artifact.

    Attributes
    ----------
    name : str
        Controller name (the file's ``name``).
    dt_s : float
        Sample time, s.
    A, B, C, D : ndarray of float64, shapes (n, n), (n, 3), (1, n), (1, 3)
        Discrete state space, read-only.
    inputs, outputs : tuple of str
        `INPUTS` and `OUTPUTS`.
    design : dict
        Provenance (method, weights, gamma, orders, plant parameter hash, tool versions).
    friction_compensation : dict or None
        Compensator description for `eps_rt.friction.make_compensator`.
    sha256 : str
        Hex SHA-256 of ``raw``.
    raw : bytes
        The file's bytes as loaded (attached to every log).
    source : str
        Where it came from (path, or ``<bytes>``).
    """

    name: str
    dt_s: float
    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    inputs: tuple[str, ...]
    outputs: tuple[str, ...]
    design: dict[str, Any]
    friction_compensation: dict[str, Any] | None
    sha256: str
    raw: bytes = field(repr=False)
    source: str = "<bytes>"

    @property
    def order(self) -> int:
        """Number of states n."""
        return int(self.A.shape[0])

    def to_dict(self) -> dict[str, Any]:
        """The JSON document of this artifact (see `artifact_to_dict`)."""
        return artifact_to_dict(
            name=self.name, dt_s=self.dt_s, A=self.A, B=self.B, C=self.C, D=self.D,
            design=self.design, friction_compensation=self.friction_compensation,
        )


LIMIT_KEYS = ("torque_limit_nm", "rate_limit_nm_per_s")
"""Keys of ``design.loop_limits``: the command limits [Nm], [Nm/s] a controller was designed
and checked at (``eps-design build`` records its design file's ``[loop]`` table there)."""


def designed_limits(design: Any, source: str = "<bytes>") -> dict[str, float]:
    """The limits of ``design["loop_limits"]`` that the artifact records, by `LIMIT_KEYS`
    name (``{}`` without the record: an artifact built before it, or by hand).

    The service takes them where its config leaves a limit at the default
    (`eps_rt.config.take_designed_limits`), as the design toolchain's simulations do.

    Raises
    ------
    ArtifactError
        A record that is no object, an unknown key, or a limit that is no positive, finite
        number.
    """
    record = design.get("loop_limits") if isinstance(design, dict) else None
    if record is None:
        return {}
    if not isinstance(record, dict):
        raise ArtifactError(f"{source}: design.loop_limits must be an object of "
                            f"{' and '.join(LIMIT_KEYS)}")
    unknown = sorted(set(record) - set(LIMIT_KEYS))
    if unknown:
        raise ArtifactError(f"{source}: design.loop_limits: unknown key(s) {', '.join(unknown)}"
                            f" (known: {', '.join(LIMIT_KEYS)})")
    limits = {}
    for key in LIMIT_KEYS:
        if key not in record:
            continue
        value = record[key]
        if beyond_float(value):                                 # not a line of its digits
            raise ArtifactError(f"{source}: design.loop_limits.{key} = {beyond_float(value)}")
        if (isinstance(value, bool) or not isinstance(value, int | float)
                or not (math.isfinite(value) and value > 0)):
            raise ArtifactError(f"{source}: design.loop_limits.{key} = {shown(value)}: must be a "
                                f"positive, finite number")
        limits[key] = float(value)
    return limits


def resolve_artifact_path(name_or_path: str | Path) -> Path:
    """File of a bare controller NAME (in `artifacts_dir`), or the given path.

    Anything with a suffix or a path separator is a path; a bare name ``NAME`` is
    ``controllers/artifacts/NAME.json``; the name ``default`` is the one
    ``controllers/artifacts/DEFAULT`` names.
    """
    text = str(name_or_path)
    if isinstance(name_or_path, Path) or "/" in text or os.sep in text or Path(text).suffix:
        return Path(name_or_path)
    if text == DEFAULT_CONTROLLER:
        text = default_controller_name()
    return artifacts_dir() / f"{text}.json"


def load_artifact(name_or_path: str | Path, *, expected_dt_s: float | None = None) -> Artifact:
    """Load and validate a controller artifact.

    Parameters
    ----------
    name_or_path : str or Path
        A bare controller name (looked up in ``controllers/artifacts/``) or a file path.
    expected_dt_s : float, optional
        The loop period, s; the artifact's ``dt`` must equal it (relative tolerance 1e-9).

    Returns
    -------
    Artifact

    Raises
    ------
    ArtifactError
        Missing file, or any validation failure (module docstring), in one line.
    """
    if "\x00" in str(name_or_path):   # from a TOML "\u0000": open() raised ValueError
        raise ArtifactError(f"controller artifact {str(name_or_path)!r}: a file name cannot"
                            " hold a NUL character")
    path = resolve_artifact_path(name_or_path)
    if is_special_file(path):    # a FIFO blocked eps-rt run's start-up in open()
        raise ArtifactError(f"controller artifact {path}: {SPECIAL_FILE}")
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        if path.parent == artifacts_dir() and path.suffix == ".json":
            known = sorted(p.stem for p in path.parent.glob("*.json"))
            try:                # 'default' is a name too, whichever artifact DEFAULT names
                known.insert(0, f"{DEFAULT_CONTROLLER} (= {default_controller_name()})")
            except ArtifactError:
                pass
            # a bare name is looked up among the committed artifacts only: 'my_pi' for the
            # ./my_pi.json just written was refused with no word of that file
            here = [f for f in (Path(f"{path.stem}.json"), Path(path.stem)) if f.is_file()]
            raise ArtifactError(
                f"no controller artifact {path.stem!r} in {path.parent}"
                f" (available: {', '.join(known) or 'none'})"
                + (f"; a file here is named by its path: ./{here[0]}" if here else "")
            ) from None
        raise ArtifactError(f"controller artifact {path} does not exist") from None
    except OSError as error:
        raise ArtifactError(f"cannot read controller artifact {path}: {error}") from error
    return parse_artifact(raw, source=str(path), expected_dt_s=expected_dt_s)


class _BeyondFloat(float):
    """A JSON number such as ``1e400`` that float() makes inf, with its text for the refusal."""

    text: str


def _parse_float(text: str) -> float:
    value = float(text)
    if math.isinf(value):
        beyond = _BeyondFloat(value)
        beyond.text = text
        return beyond
    return value


class _DuplicateKeyError(Exception):
    """A JSON object that names a key twice (json.loads keeps the last, without a word)."""


def _unique_keys(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    doc: dict[str, Any] = {}
    for key, value in pairs:
        if key in doc:
            raise _DuplicateKeyError(key)
        doc[key] = value
    return doc


def _beyond_text(value: _BeyondFloat) -> str:
    text = value.text if len(value.text) <= 24 else f"a number of {len(value.text)} characters"
    return f"{text}, beyond the float64 range"


def parse_artifact(
    raw: bytes, *, source: str = "<bytes>", expected_dt_s: float | None = None
) -> Artifact:
    """Validate artifact bytes (a file, or the attachment of a log) and return the Artifact.

    Parameters
    ----------
    raw : bytes
        UTF-8 JSON document.
    source : str
        Named in error messages.
    expected_dt_s : float, optional
        See `load_artifact`.
    """
    try:
        # decoded here: json.loads would take UTF-16 and UTF-32 bytes too (RFC 8259: UTF-8);
        # a leading UTF-8 BOM it took, and so does this (RFC 8259 allows a parser to)
        doc = json.loads(bytes(raw).decode("utf-8-sig"), parse_float=_parse_float,
                         object_pairs_hook=_unique_keys)
    except _DuplicateKeyError as error:
        # an edited copy with the old "A" left above the new one ran the new one; a
        # MATLAB struct cannot hold two, so this is a hand edit
        raise ArtifactError(f"{source}: key {shown(error.args[0])} appears twice in one object"
                            " (JSON readers differ on which one counts)") from None
    except UnicodeDecodeError as error:
        raise ArtifactError(f"{source}: not UTF-8 text ({error.reason})") from None
    except json.JSONDecodeError as error:
        raise ArtifactError(
            f"{source}: not JSON ({error.msg} at line {error.lineno} column {error.colno})"
        ) from None
    except RecursionError:
        raise ArtifactError(f"{source}: not an artifact (JSON nested too deeply)") from None
    except ValueError as error:     # an integer of more than 4300 digits (int_max_str_digits)
        raise ArtifactError(f"{source}: not an artifact ({str(error).split(';')[0]})") from None
    if not isinstance(doc, dict):
        raise ArtifactError(f"{source}: top level must be a JSON object")
    if "format" not in doc:     # was 'format is None', a value the file does not hold
        raise ArtifactError(f"{source}: no format key: an artifact says"
                            f" \"format\": \"{FORMAT}\"")
    if doc["format"] != FORMAT:
        raise ArtifactError(f"{source}: format is {shown(doc['format'])}, expected {FORMAT!r}")
    missing = [key for key in _REQUIRED if key not in doc]
    if missing:
        raise ArtifactError(f"{source}: missing key(s) {', '.join(missing)}")
    unknown = sorted(set(doc) - set(_REQUIRED) - set(_OPTIONAL))
    if unknown:
        raise ArtifactError(
            f"{source}: unknown key(s) {', '.join(shown(key) for key in unknown)} (an artifact"
            f" has {', '.join(_REQUIRED)} and optionally {', '.join(_OPTIONAL)}; notes and"
            f" provenance go into design)")
    name = doc["name"]
    if not isinstance(name, str) or not name.strip():
        raise ArtifactError(f"{source}: name must be a non-empty string")
    if not name.isprintable():
        # it goes into the start-up line, /eps/event texts and file names of reports
        raise ArtifactError(f"{source}: name {name!r} holds a control character")
    if "/" in name:
        # it names files too: replay --controller's NAME_vs_OTHER folder was a ValueError
        raise ArtifactError(f"{source}: name {name!r} holds a '/' (it names files, e.g. replay's"
                            " comparison folder): write it without one")
    dt_s = _dt(doc["dt"], source, expected_dt_s)
    for key, expected in (("inputs", INPUTS), ("outputs", OUTPUTS)):
        if not isinstance(doc[key], list) or tuple(doc[key]) != expected:
            given = doc[key]
            # the same names in another order: a controller from another tool, whose matrices
            # are in its own order; the loader does not reorder them
            reordered = (isinstance(given, list) and all(isinstance(g, str) for g in given)
                         and sorted(given) == sorted(expected))
            raise ArtifactError(f"{source}: {key} are {shown(given)}, "
                                f"expected {list(expected)!r}"
                                + ("; the loader does not reorder: permute the columns of B and"
                                   " D to this order" if reordered else ""))
    A, B, C, D = (_matrix(doc[key], key, source) for key in ("A", "B", "C", "D"))
    A, B, C, D = _check_shapes(A, B, C, D, source)
    _check_stable(A, source)
    _check_output_scale(C, source)
    if not isinstance(doc["design"], dict):
        raise ArtifactError(f"{source}: design must be an object")
    designed_limits(doc["design"], source)
    friction = doc.get("friction_compensation")
    if friction is not None and not isinstance(friction, dict):
        raise ArtifactError(f"{source}: friction_compensation must be an object or null")
    try:
        make_compensator(friction, dt_s)
    except ArtifactError as error:
        raise ArtifactError(f"{source}: {error}") from None
    for matrix in (A, B, C, D):
        matrix.flags.writeable = False
    return Artifact(
        name=name, dt_s=dt_s, A=A, B=B, C=C, D=D, inputs=INPUTS, outputs=OUTPUTS,
        design=doc["design"], friction_compensation=friction,
        sha256=hashlib.sha256(raw).hexdigest(), raw=bytes(raw), source=source,
    )


def _dt(value: Any, source: str, expected_dt_s: float | None) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ArtifactError(f"{source}: dt must be a number in s, got {shown(value)}")
    if beyond_float(value):
        raise ArtifactError(f"{source}: dt = {beyond_float(value)}")
    if isinstance(value, _BeyondFloat):
        raise ArtifactError(f"{source}: dt = {_beyond_text(value)}")
    dt_s = float(value)
    if not math.isfinite(dt_s) or dt_s <= 0.0:
        raise ArtifactError(f"{source}: dt = {dt_s!r} s must be positive and finite")
    if expected_dt_s is not None and not (
        abs(dt_s - expected_dt_s) <= DT_RELATIVE_TOLERANCE * expected_dt_s
    ):
        given, loop = shown_apart(dt_s, expected_dt_s)
        raise ArtifactError(
            f"{source}: dt = {given} s does not match the loop period {loop} s"
            f" ({1.0 / expected_dt_s:g} Hz)"
        )
    return dt_s


def _matrix(value: Any, key: str, source: str) -> np.ndarray:
    if _is_number(value):       # MATLAB's jsonencode writes a 1x1 matrix as a bare number
        raise ArtifactError(f"{source}: {key} must be a list of rows, got the number"
                            f" {shown(value)}: a 1x1 matrix is [[{shown(value)}]]")
    if not isinstance(value, list):
        raise ArtifactError(f"{source}: {key} must be a list of rows")
    if not value:
        return np.zeros((0, 0))
    if all(_is_number(number) or number is None for number in value):
        # MATLAB's jsonencode writes a vector (one row) flat
        count = f"{len(value)} number{'s' if len(value) != 1 else ''}"
        raise ArtifactError(f"{source}: {key} must be a list of rows (lists of numbers), got a"
                            f" flat list ({count}): one row is written [[...]]")
    if not all(isinstance(row, list) for row in value):
        raise ArtifactError(f"{source}: {key} must be a list of rows (lists of numbers)")
    width = len(value[0])
    for i, row in enumerate(value):
        if len(row) != width:
            raise ArtifactError(f"{source}: {key} row {i} has {len(row)} entries, row 0 {width}")
        for j, number in enumerate(row):
            if number is None:
                raise ArtifactError(f"{source}: {key}[{i}][{j}] = null is not a number"
                                    f" (MATLAB's jsonencode writes NaN and Inf as null)")
            if isinstance(number, bool) or not isinstance(number, (int, float)):
                raise ArtifactError(f"{source}: {key}[{i}][{j}] = {shown(number)} is not a number")
            if beyond_float(number):
                raise ArtifactError(f"{source}: {key}[{i}][{j}] = {beyond_float(number)}")
            if isinstance(number, _BeyondFloat):
                raise ArtifactError(f"{source}: {key}[{i}][{j}] = {_beyond_text(number)}")
            if not math.isfinite(number):
                raise ArtifactError(f"{source}: {key}[{i}][{j}] = {number!r} is not finite")
    return np.array(value, dtype=np.float64).reshape(len(value), width)


def _is_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def _check_shapes(
    A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray, source: str
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    n = A.shape[0]
    n_in, n_out = len(INPUTS), len(OUTPUTS)
    if n == 0:  # static gain: B = [] and C = [[]] are the natural spellings
        B = B.reshape(0, n_in) if B.size == 0 else B
        C = C.reshape(n_out, 0) if C.size == 0 and C.shape[0] in (0, n_out) else C
    expected = {"A": (n, n), "B": (n, n_in), "C": (n_out, n), "D": (n_out, n_in)}
    for key, matrix in zip("ABCD", (A, B, C, D), strict=True):
        if matrix.shape != expected[key]:
            raise ArtifactError(
                f"{source}: {key} is {matrix.shape[0]}x{matrix.shape[1]}, expected"
                f" {expected[key][0]}x{expected[key][1]} (n = {n} states, 3 inputs, 1 output)"
            )
    return A, B, C, D


def _eigenvalue(z: complex, digits: int) -> str:
    """``z`` for a refusal: real when it is, to ``digits`` significant digits."""
    z = complex(z)
    return f"{z.real:.{digits}g}" if z.imag == 0.0 else f"{z:.{digits}g}"


def _check_stable(A: np.ndarray, source: str) -> None:
    n = A.shape[0]
    if n == 0:
        return
    eigenvalues = np.linalg.eigvals(A)
    # a Jordan block at z = 1 first: in general coordinates its eigenvalues split by about
    # sqrt(eps), and one of them would be called unstable (|z| = 1 + 1e-8) or marginal
    at_one = int(np.sum(np.abs(eigenvalues - 1.0) <= INTEGRATOR_TOLERANCE))
    if at_one > 1:
        gains = np.linalg.svd(A - np.eye(n), compute_uv=False)
        independent = int(np.sum(gains <= INTEGRATOR_TOLERANCE * max(1.0, float(gains[0]))))
        if independent < at_one:
            raise ArtifactError(
                f"{source}: A has a double integrator at z = 1 ({at_one} eigenvalues there,"
                f" {independent} independent: a Jordan block, whose state ramps even with zero"
                " input); integrators must be simple"
            )
    for z in eigenvalues:
        magnitude = abs(z)
        if magnitude > 1.0 + UNSTABLE_TOLERANCE:
            # |z| to 9 digits: 1.0000005 is unstable, and '1' would not say why
            raise ArtifactError(
                f"{source}: A has an unstable eigenvalue z = {_eigenvalue(z, 9)}"
                f" (|z| = {magnitude:.9g} > 1)"
            )
        if magnitude >= 1.0 - INTEGRATOR_TOLERANCE and abs(z - 1.0) > INTEGRATOR_TOLERANCE:
            raise ArtifactError(
                f"{source}: A has a marginal eigenvalue z = {_eigenvalue(z, 6)} on the unit"
                " circle that is not an integrator (z = 1)"
            )


def _check_output_scale(C: np.ndarray, source: str) -> None:
    """``C C^T`` is a finite float: the executor's anti-windup observer
    (`eps_rt.executor.observer_gain`) divides by it, and an overflow there was numpy's
    RuntimeWarnings and a refusal that blamed an invisible mode."""
    with np.errstate(over="ignore"):
        squares = float(C[0] @ C[0]) if C.size else 0.0
    if not math.isfinite(squares):
        raise ArtifactError(
            f"{source}: C is too large: the sum of its squares overflows a float64 (largest"
            f" |entry| {float(np.max(np.abs(C))):.6g}), and the executor's anti-windup divides"
            " by it"
        )


def artifact_to_dict(
    *,
    name: str,
    dt_s: float,
    A: Any,
    B: Any,
    C: Any,
    D: Any,
    design: dict[str, Any],
    friction_compensation: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """The JSON document (plain lists and floats) of an artifact; not yet validated.

    Parameters
    ----------
    name : str
        Controller name.
    dt_s : float
        Sample time, s.
    A, B, C, D : array_like, shapes (n, n), (n, 3), (1, n), (1, 3)
        Discrete state space (inputs `INPUTS`, output `OUTPUTS`).
    design : dict
        Provenance; numpy scalars and arrays in it are converted to JSON numbers and lists.
    friction_compensation : dict, optional
        Compensator description; left out of the document when None.
    """
    doc: dict[str, Any] = {
        "format": FORMAT,
        "name": name,
        "dt": float(dt_s),
        "inputs": list(INPUTS),
        "outputs": list(OUTPUTS),
    }
    for key, matrix in zip("ABCD", (A, B, C, D), strict=True):
        array = _real_matrix(matrix, key, name)
        doc[key] = [[float(v) for v in row] for row in np.atleast_2d(array)] if array.size else (
            [[]] if key == "C" else []
        )
    doc["design"] = _plain(design)
    if friction_compensation is not None:
        doc["friction_compensation"] = _plain(friction_compensation)
    return doc


def _real_matrix(matrix: Any, key: str, name: str) -> np.ndarray:
    """``matrix`` as float64; a complex one (a modal realisation) is refused: casting it
    dropped the imaginary parts, with only numpy's ComplexWarning, and wrote another
    controller."""
    try:
        array = np.asarray(matrix)
        if not np.iscomplexobj(array):
            return np.asarray(array, dtype=np.float64)
    except (TypeError, ValueError) as error:    # text, None, rows of different lengths
        reason = str(error).splitlines()[0].split(". ")[0]
        raise ArtifactError(f"artifact {name!r}: {key} is no matrix of numbers ({reason})"
                            ) from None
    if np.any(array.imag != 0):
        i, j = np.argwhere(np.atleast_2d(array.imag) != 0)[0]
        raise ArtifactError(
            f"artifact {name!r}: {key} is complex ({key}[{i}][{j}] ="
            f" {complex(np.atleast_2d(array)[i, j])!r}): the file holds a real realisation"
            " (a modal form with complex pairs is not one)")
    return np.asarray(array.real, dtype=np.float64)


def _plain(value: Any) -> Any:
    """numpy scalars/arrays -> Python numbers/lists, recursively (JSON-ready)."""
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, np.ndarray):
        return _plain(value.tolist())
    if isinstance(value, np.generic):
        return value.item()
    return value


def dumps_artifact(doc: dict[str, Any]) -> bytes:
    """Serialise an artifact document: one matrix row per line, floats in ``repr`` form."""

    def dump(value: Any, allow_nan: bool = False) -> str:
        try:
            return json.dumps(value, allow_nan=allow_nan, ensure_ascii=False)
        except (TypeError, ValueError) as error:
            name = doc.get("name")
            raise ArtifactError(f"artifact {name!r}: cannot write JSON: {error}") from None

    lines = ["{"]
    items = list(doc.items())
    for index, (key, value) in enumerate(items):
        comma = "," if index < len(items) - 1 else ""
        if key in ("A", "B", "C", "D") and value and value != [[]]:
            # NaN/inf written as tokens here, so validation can name the entry
            rows = ",\n".join(f"    {dump(row, allow_nan=True)}" for row in value)
            lines.append(f'  "{key}": [\n{rows}\n  ]{comma}')
        elif isinstance(value, dict) and value:
            try:
                body = json.dumps(value, indent=2, allow_nan=False, ensure_ascii=False)
            except (TypeError, ValueError) as error:   # a complex number in design, a NaN
                raise ArtifactError(f"artifact {doc.get('name')!r}: cannot write JSON:"
                                    f" {key}: {error}") from None
            lines.append(f"  {dump(key)}: {body.replace(chr(10), chr(10) + '  ')}{comma}")
        else:
            lines.append(f"  {dump(key)}: {dump(value)}{comma}")
    lines.append("}")
    return ("\n".join(lines) + "\n").encode("utf-8")


def write_artifact(
    path: str | Path,
    *,
    name: str,
    dt_s: float,
    A: Any,
    B: Any,
    C: Any,
    D: Any,
    design: dict[str, Any],
    friction_compensation: dict[str, Any] | None = None,
) -> Path:
    """Validate and write an artifact (atomically: temporary file, then rename).

    Parameters are those of `artifact_to_dict`; ``path`` is the target file (parents are
    created). Returns the path written.

    Raises
    ------
    ArtifactError
        The artifact would not load (same checks as `load_artifact`); nothing is written.
    """
    path = Path(path)
    doc = artifact_to_dict(
        name=name, dt_s=dt_s, A=A, B=B, C=C, D=D, design=design,
        friction_compensation=friction_compensation,
    )
    try:
        raw = dumps_artifact(doc)
    except ValueError as error:  # NaN/inf in a matrix: say which
        raise ArtifactError(f"{path}: {error}") from None
    parse_artifact(raw, source=str(path))
    path.parent.mkdir(parents=True, exist_ok=True)
    temporary = path.with_name(f".{path.name}.tmp")
    temporary.write_bytes(raw)
    os.replace(temporary, path)
    return path
