"""Controller executor: steps a discrete state-space artifact with limits and anti-windup.

Per sample, with inputs ``y = (torque_ref_nm, torque_nm, rotor_velocity_radps)``:

1. ``u_lti = C x + D y``; ``u = u_lti + f`` with ``f`` the friction compensator's torque, if
   the artifact has one (`eps_rt.friction`);
2. the command ``u_cmd`` is ``u`` clamped to ``+-torque_limit_nm`` and to
   ``u_prev +- rate_limit_nm_per_s * dt`` (the previous command +- one step of the rate limit);
3. ``x <- A x + B y + L (u_cmd - u)``.

Anti-windup (step 3) is the observer form of a general state-space controller (Åström and
Wittenmark, "Computer-Controlled Systems", section on integrator windup; equivalent to
back-calculation for a PI): written as ``x <- (A - L C) x + (B - L D) y + L (u_cmd - f)``, the
controller becomes an observer driven by the command that was really applied, so under
saturation its state follows what the actuator does instead of integrating the unachievable
error. While the command is not limited, ``u_cmd - u = 0`` and the controller is exactly the
artifact's. ``L`` is the steady-state Kalman predictor gain of the pair (A, C) with process
covariance ``I`` (in the artifact's state coordinates) and measurement covariance ``C C^T``
(which makes L independent of the output's scaling): ``L = A P C^T (C P C^T + C C^T)^{-1}``,
``P`` the stabilising solution of the filter Riccati equation, solved here with numpy by the
structure-preserving doubling algorithm. It makes ``A - L C`` stable whenever every mode on
the unit circle (the integrators) is visible in the output; otherwise the constructor refuses
``anti_windup=True``. For a PI controller this gives L = 0.618 (A - L C = 0.382). The applied
command includes the rate limit, so while the rate limit bites the controller accepts the slower
command too (it ramps more slowly than the bare limiter, and does not wind up on long ramps).

Bumpless start (`ControllerExecutor.reset`): the state is the least-squares steady state for the
given inputs, ``min |(I - A) x - B y|``, subject to ``C x + D y = motor_torque_nm`` exactly
(solved in the null space of C), so the first command equals the given torque when the first
step sees the same inputs. With ``C = 0`` (a static gain) no state can do that; then the rate
limit bounds the step.

Non-finite values: a NaN or inf input, or a non-finite compensator output or state, makes the
step a *safe hold*: the state is not updated (it stays finite), the command moves from the
previous one towards 0 by at most the rate limit, ``nonfinite_steps`` counts it, and
``last_lti_nm``, ``last_friction_nm`` and so ``last_unlimited_nm`` are NaN: the held command
has no LTI or friction part (0 would read as a compensator that gave nothing). Those three are
diagnostics for tests and studies; the service's core reads none of them (it sees the hold in
``nonfinite_steps`` and stops with NAN_VALUE), so no NaN of theirs reaches a command, a status
frame, a log record or a replay. The executor only guarantees that the command stays finite
and within both limits, whatever the inputs.

Implementation: for orders up to `PYTHON_MAX_ORDER` the products are compiled once into
straight-line Python float code (coefficients as literals, written with ``repr`` so they are the
artifact's float64 numbers exactly; exact zeros skipped), which at these orders is faster than
numpy's per-call overhead (``scripts/bench_executor.py``). Python float arithmetic is IEEE 754
double without fused multiply-add and evaluates left to right, so a replay reproduces every
command bit for bit on any machine; above that order numpy matmul is used (deterministic on one
machine and BLAS build).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Literal

import numpy as np

from eps_rt.artifact import Artifact
from eps_rt.errors import ArtifactError, ConfigError
from eps_rt.friction import FrictionCompensator, make_compensator

PYTHON_MAX_ORDER = 14
"""Largest order stepped with compiled Python floats under ``implementation="auto"``."""

BEHAVIOUR_VERSION = 5
"""The executor's numeric behaviour: raised by every change that alters a command's bits.

Logs record it (metadata ``executor.behaviour``, :func:`eps_rt.mcaplog.build_metadata`) and
``eps-rt replay`` says so when a log's value is not this one, since the same artifact on the
same inputs then need not give the same commands. Changes 1-4 are in the bumpless start
(`ControllerExecutor.reset`), so commands differ from the first activation on; 5 is in the
core that runs the executor (`eps_rt.core.ControlCore`), counted here because a log's
commands change with it all the same:

1. be80008: the least-squares steady state of the one input sample given, solved at each
   reset (an SVD and lstsq, untruncated).
2. 675c87a: the same solution as a map computed when the executor is built (``G y + g u``);
   its state differs from 1's in the last bits (up to 6e-8 relative for hinf_modified_fc),
   so the controller output does (1e-15 to 2e-11 Nm in the next steps), rarely the command
   on its 1 mNm grid.
3. 5cabd8b: the steady state of a loop at rest on its reference (inputs ``r, r, 0``), not of
   the sample given: no activation bump at rest, but derivative filters kick at a re-arm.
4. d72072a: the least-squares steady state of the sample given again, truncated at
   `BUMPLESS_RCOND` so the near-integrator modes are left out of the fit.
5. 0a7489a: the stop ramp counts the loop periods since the last cycle, not the cycles run,
   so it keeps its wall time after missed deadlines while the core's one-period rate clamp
   lets the step through (`eps_rt.safety.TorqueRamp.next`). Commands
   differ only in a stop ramp whose cycles ran late; a log without a missed deadline there
   (every lockstep log) gives the same commands as with 4.

Not counted: 8319887 moved orders 15 and 16 from compiled floats to numpy stepping (their
rounding may differ), a minute after the first service commit and for orders no committed
artifact has. Nor the friction compensator's changes before d72072a (eps_rt/friction.py:
ff763c6, 1993e6c, 18871d1, 303df7f, f57a2d9, c32c710), whose effect on the commands of an
artifact with a ``friction_compensation`` object was not measured: a log of such an artifact
from before them may differ for that reason too. Logs written before this constant was logged
carry no value (any of 1-4).
"""

Implementation = Literal["auto", "python", "numpy"]


def observer_gain(A: np.ndarray, C: np.ndarray) -> np.ndarray:
    """Anti-windup gain L, shape (n,): the Kalman predictor gain of (A, C), Q = I, R = C C^T.

    Parameters
    ----------
    A : ndarray, shape (n, n)
    C : ndarray, shape (1, n)

    Returns
    -------
    ndarray, shape (n,)
        ``L`` with ``A - L C`` Schur stable; zeros when ``C = 0`` (the state cannot wind up
        the command then).

    Raises
    ------
    ArtifactError
        No stabilising L: a mode on the unit circle is not visible in the output.
    """
    n = A.shape[0]
    c = np.asarray(C, dtype=np.float64).reshape(n)
    r = float(c @ c)
    if n == 0 or r == 0.0:
        return np.zeros(n)
    refusal = ArtifactError(
        "anti-windup: no stabilising observer gain (a mode on the unit circle is not"
        " visible in the controller output): every integrator must be seen by C; remove"
        " the hidden one or make it visible (ControllerExecutor(..., anti_windup=False)"
        " runs it without anti-windup, in Python only)")
    if _hidden_unit_circle_mode(A, c):
        raise refusal
    eye = np.eye(n)
    # SDA for P = A P A' - A P c (c'P c + r)^-1 c'P A' + I (dual of the control DARE)
    a_k, g_k, h_k = A.T.copy(), np.outer(c, c) / r, eye.copy()
    try:
        for _ in range(100):
            w = eye + g_k @ h_k
            v1 = np.linalg.solve(w, a_k)
            v2 = np.linalg.solve(w, g_k)
            h_next = h_k + a_k.T @ h_k @ v1
            g_k = g_k + a_k @ v2 @ a_k.T
            a_k = a_k @ v1
            done = np.linalg.norm(h_next - h_k) <= 1e-13 * np.linalg.norm(h_next)
            h_k = h_next
            if done or not np.all(np.isfinite(h_k)):
                break
    except np.linalg.LinAlgError:       # a singular step: no gain (a traceback before)
        raise refusal from None
    gain = A @ h_k @ c / (c @ h_k @ c + r)
    if not np.all(np.isfinite(gain)):
        radius = math.inf
    else:
        radius = float(np.max(np.abs(np.linalg.eigvals(A - np.outer(gain, c)))))
    if not radius < 1.0:
        raise refusal
    return gain


UNIT_CIRCLE_TOL = 1e-6
"""A mode with ``|z| >= 1 - UNIT_CIRCLE_TOL`` (slower than a million samples) counts as an
integrator for the observer's visibility test."""


def _hidden_unit_circle_mode(A: np.ndarray, c: np.ndarray) -> bool:
    """Whether a mode of ``A`` on (or, to rounding, at) the unit circle is unobservable from
    ``c`` (the PBH test: ``[z I - A; c]`` loses rank). The observer's spectral radius alone
    decided it before, and rounding took a hidden integrator as 0.9999999999999993 < 1 in one
    set of coordinates and refused it in another."""
    n = A.shape[0]
    scale = max(1.0, float(np.linalg.norm(A, 2)), float(np.linalg.norm(c)))
    for z in np.linalg.eigvals(A):
        if abs(z) < 1.0 - UNIT_CIRCLE_TOL:
            continue
        pbh = np.vstack([z * np.eye(n) - A, c.reshape(1, n)])
        if np.linalg.svd(pbh, compute_uv=False)[-1] <= 1e-9 * scale:
            return True
    return False


BUMPLESS_RCOND = 1e-3
"""Relative gain below which `bumpless_state` leaves a mode of ``I - A`` unset (a mode slower
than about a thousand samples: the integrators)."""


def bumpless_state(
    A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray, y: np.ndarray, u: float
) -> np.ndarray:
    """State x, shape (n,), with ``C x + D y = u`` nearest to the steady state for ``y``,
    leaving the near-integrator modes alone.

    Minimises ``|(I - A) x - B y|`` over the affine set ``C x = u - D y`` (exact; least
    squares in the null space of C, truncated at `BUMPLESS_RCOND`); with ``C = 0`` it is the
    least-squares steady state, truncated the same way.

    Why both parts. The fast modes (derivative filters, observers) must sit at their steady
    state for the inputs given, or the first steps kick: with every mode set as if the error
    were zero, re-arming pid and cascade inside a 1 Nm step at 0.67 Nm swung the torque to
    -0.85 and -0.89 Nm. The near-integrator modes must not: ``y`` is one noisy sample, and
    the steady state of hinf_modified's near-integrator (pole 0.99992, DC gain 384 Nm/Nm) for
    the error it shows is a torque the loop then drives towards. Untruncated, a reset at rest
    on a 5 mNm, 0.03 rad/s noise sample set the state of a 1.9 Nm command (every activation
    at rest bumped the torque by 0.27-0.50 Nm on the simulated bench), and re-arming in that
    step drove the torque to 15.4 Nm. The truncation drops the directions of ``(I - A)`` on
    the null space of C whose gain is below `BUMPLESS_RCOND` of the largest, i.e. modes that
    take more than about a thousand samples to settle, and leaves them at their least norm.
    """
    n = A.shape[0]
    if n == 0:
        return np.zeros(0)
    c = C.reshape(n)
    target = u - float(D.reshape(-1) @ y)
    m = np.eye(n) - A
    b = B @ y
    norm_c2 = float(c @ c)
    if norm_c2 == 0.0:
        return np.linalg.lstsq(m, b, rcond=BUMPLESS_RCOND)[0]
    particular = c * (target / norm_c2)
    _, _, vt = np.linalg.svd(c.reshape(1, n))
    null = vt[1:].T  # shape (n, n-1), orthonormal basis of {x : c x = 0}
    if null.shape[1] == 0:
        return particular
    z = np.linalg.lstsq(m @ null, b - m @ particular, rcond=BUMPLESS_RCOND)[0]
    return particular + null @ z


def bumpless_map(A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray] | None:
    """`bumpless_state` as the linear map it is: ``x = G @ y + g * u``, G shape (n, 3), g (n,).

    Computed once when an executor is built, so a (re)start inside the loop is a product of
    a few numbers instead of an SVD and a least-squares solve (up to 3 ms on the first call,
    a missed deadline at every recovery). None if the decomposition fails or is not finite.
    """
    n = A.shape[0]
    columns = []
    try:
        with np.errstate(all="ignore"):
            for y, u in ((np.eye(3)[0], 0.0), (np.eye(3)[1], 0.0), (np.eye(3)[2], 0.0),
                         (np.zeros(3), 1.0)):
                columns.append(bumpless_state(A, B, C, D, y, u) if n else np.zeros(0))
    except np.linalg.LinAlgError:
        return None
    G, g = np.column_stack(columns[:3]) if n else np.zeros((0, 3)), columns[3]
    if not (np.all(np.isfinite(G)) and np.all(np.isfinite(g))):
        return None
    return G, g


def _affine(coefficients: np.ndarray, names: list[str]) -> str:
    terms = [f"{float(k)!r}*{v}" for k, v in zip(coefficients, names, strict=True) if k != 0.0]
    return " + ".join(terms) if terms else "0.0"


def _compile(A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray,
             L: np.ndarray | None) -> tuple[Callable[..., float], Callable[..., tuple]]:
    """Straight-line float code: ``out(*x, r, t, w) -> u`` and ``update(*x, r, t, w, e) -> x``."""
    n = A.shape[0]
    xs = [f"x{i}" for i in range(n)]
    names = [*xs, "r", "t", "w"]
    args = ", ".join(names)
    out_src = f"def out({args}):\n    return {_affine(np.concatenate([C[0], D[0]]), names)}\n"
    rows = []
    for i in range(n):
        row = _affine(np.concatenate([A[i], B[i]]), names)
        if L is not None and L[i] != 0.0:
            row = f"{row} + {float(L[i])!r}*e"
        rows.append(f"({row})")
    update_src = f"def update({args}, e):\n    return ({', '.join(rows)}{',' if n else ''})\n"
    namespace: dict[str, object] = {}
    exec(compile(out_src + update_src, "<eps_rt.executor>", "exec"), namespace)
    return namespace["out"], namespace["update"]  # type: ignore[return-value]


class ControllerExecutor:
    """Run one controller artifact sample by sample, with limits and anti-windup.

    Parameters
    ----------
    artifact : Artifact
        The validated controller (`eps_rt.artifact.load_artifact`).
    torque_limit_nm : float
        Command saturation, Nm (> 0); the command stays in ``[-limit, +limit]``.
    rate_limit_nm_per_s : float
        Torque-rate limit, Nm/s (> 0, ``inf`` for none); per sample ``rate * artifact.dt_s``.
    anti_windup : bool, default True
        Observer-form correction with the limited command (module docstring).
    implementation : {"auto", "python", "numpy"}, default "auto"
        Stepping code; "auto" is compiled Python floats up to `PYTHON_MAX_ORDER`, numpy above.

    Attributes
    ----------
    last_lti_nm, last_friction_nm : float
        The LTI output ``C x + D y`` and the friction compensator's torque (0 without one) of
        the last step, Nm, before the limits; NaN after a safe hold (module docstring).
    nonfinite_steps : int
        Steps that were safe holds.

    Raises
    ------
    ConfigError
        A limit is not positive or NaN, or ``implementation`` is unknown.
    ArtifactError
        The friction compensation is unsupported, or anti-windup has no stabilising gain.
    """

    def __init__(
        self,
        artifact: Artifact,
        *,
        torque_limit_nm: float,
        rate_limit_nm_per_s: float,
        anti_windup: bool = True,
        implementation: Implementation = "auto",
    ) -> None:
        if not (math.isfinite(torque_limit_nm) and torque_limit_nm > 0.0):
            raise ConfigError(f"torque_limit_nm = {torque_limit_nm!r} must be positive, finite")
        if not rate_limit_nm_per_s > 0.0:
            raise ConfigError(f"rate_limit_nm_per_s = {rate_limit_nm_per_s!r} must be positive")
        if implementation not in ("auto", "python", "numpy"):
            raise ConfigError(f"implementation = {implementation!r}: use auto, python or numpy")
        self.artifact = artifact
        self.torque_limit_nm = float(torque_limit_nm)
        self.rate_limit_nm_per_s = float(rate_limit_nm_per_s)
        self.anti_windup = anti_windup
        self._du_max = self.rate_limit_nm_per_s * artifact.dt_s
        A, B, C, D = artifact.A, artifact.B, artifact.C, artifact.D
        self.observer_gain: np.ndarray | None = observer_gain(A, C) if anti_windup else None
        if implementation == "auto":
            implementation = "python" if artifact.order <= PYTHON_MAX_ORDER else "numpy"
        self.implementation: str = implementation
        if implementation == "python":
            self._out, self._update = _compile(A, B, C, D, self.observer_gain)
        else:
            self._out, self._update = self._numpy_functions()
        self._friction: FrictionCompensator | None = make_compensator(
            artifact.friction_compensation, artifact.dt_s
        )
        self._x: tuple[float, ...] = (0.0,) * artifact.order
        self._bumpless = bumpless_map(artifact.A, artifact.B, artifact.C, artifact.D)
        self._u_prev = 0.0
        self.last_lti_nm = 0.0
        self.last_friction_nm = 0.0
        self.nonfinite_steps = 0
        """Steps that were safe holds because of a non-finite input, output or state."""

    def _numpy_functions(self) -> tuple[Callable[..., float], Callable[..., tuple]]:
        a = self.artifact
        n = a.order
        cd = np.concatenate([a.C[0], a.D[0]])
        ab = np.hstack([a.A, a.B])
        gain = self.observer_gain if self.observer_gain is not None else np.zeros(n)

        def out(*z: float) -> float:
            return float(cd @ np.array(z))

        def update(*z: float) -> tuple[float, ...]:
            return tuple((ab @ np.array(z[:-1]) + gain * z[-1]).tolist())

        return out, update

    @property
    def dt_s(self) -> float:
        """Sample time of the artifact, s."""
        return self.artifact.dt_s

    @property
    def state(self) -> np.ndarray:
        """Controller state x, shape (n,) (a copy)."""
        return np.array(self._x, dtype=np.float64)

    @property
    def last_unlimited_nm(self) -> float:
        """``u`` of the last step (LTI + friction) before limits, Nm; NaN after a safe hold."""
        return self.last_lti_nm + self.last_friction_nm

    @property
    def last_command_nm(self) -> float:
        """The last command returned (within both limits), Nm."""
        return self._u_prev

    def reset(
        self,
        torque_ref_nm: float,
        torque_nm: float,
        rotor_velocity_radps: float,
        motor_torque_nm: float = 0.0,
    ) -> None:
        """Bumpless (re)start: the first step with these inputs commands ``motor_torque_nm``.

        Parameters
        ----------
        torque_ref_nm, torque_nm, rotor_velocity_radps : float
            The inputs the first step is expected to see (Nm, Nm, rad/s).
        motor_torque_nm : float, default 0.0
            Torque already applied to the motor, Nm; clamped to the torque limit. A
            non-finite value counts as 0; with a non-finite input the state is set to 0.

        Notes
        -----
        A friction compensator is reset too; its first output adds to the LTI part's
        ``motor_torque_nm``, and the rate limit (counted from ``motor_torque_nm``) bounds it.
        """
        limit = self.torque_limit_nm
        u0 = float(motor_torque_nm) if math.isfinite(motor_torque_nm) else 0.0
        u0 = min(max(u0, -limit), limit)
        y = np.array([torque_ref_nm, torque_nm, rotor_velocity_radps], dtype=np.float64)
        a = self.artifact
        x = None
        if self._bumpless is not None and np.all(np.isfinite(y)):
            G, g = self._bumpless
            with np.errstate(all="ignore"):      # huge inputs: an overflow is caught below
                x = G @ y + g * u0
        if x is None or not np.all(np.isfinite(x)):
            x = np.zeros(a.order)
        self._x = tuple(float(v) for v in x)
        self._u_prev = u0
        self.last_lti_nm = u0
        self.last_friction_nm = 0.0
        if self._friction is not None:
            self._friction.reset()

    def step(self, torque_ref_nm: float, torque_nm: float, rotor_velocity_radps: float) -> float:
        """One sample: the motor-torque command, Nm, within both limits.

        Parameters
        ----------
        torque_ref_nm : float
            Steering-torque reference, Nm.
        torque_nm : float
            Measured torsion-bar torque, Nm.
        rotor_velocity_radps : float
            Measured rotor velocity, rad/s.
        """
        r, t, w = torque_ref_nm, torque_nm, rotor_velocity_radps
        prev = self._u_prev
        du = self._du_max
        # v - v == 0.0 is False exactly for NaN and +-inf
        if r - r == 0.0 and t - t == 0.0 and w - w == 0.0:
            x = self._x
            u_lti = self._out(*x, r, t, w)
            friction = self._friction
            f = friction.step(r, t, w, u_lti) if friction is not None else 0.0
            u = u_lti + f
            if u - u == 0.0:
                limit = self.torque_limit_nm
                low = prev - du
                high = prev + du
                if low < -limit:
                    low = -limit
                if high > limit:
                    high = limit
                command = low if u < low else high if u > high else u
                x_next = self._update(*x, r, t, w, command - u)
                total = sum(x_next)
                if total - total == 0.0:
                    self._x = x_next
                    self._u_prev = command
                    self.last_lti_nm = u_lti
                    self.last_friction_nm = f
                    return command
        # safe hold: keep the state, ramp the command towards 0 within the rate limit
        self.nonfinite_steps += 1
        command = prev - du if prev > du else prev + du if prev < -du else 0.0
        self._u_prev = command
        self.last_lti_nm = math.nan
        self.last_friction_nm = math.nan
        return command
