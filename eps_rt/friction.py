"""Friction compensation run beside the LTI controller (artifact key ``friction_compensation``).

An artifact may carry a ``friction_compensation`` object ``{"kind": KIND, ...parameters}``.
`make_compensator` turns it into a `FrictionCompensator`; `eps_rt.executor.ControllerExecutor`
calls its `~FrictionCompensator.step` every sample, adds the returned torque to the LTI output
and only then applies saturation, rate limit and anti-windup, so no compensator can push the
command past the limits. The kinds live in `KINDS` (kind name -> factory); an unknown kind is
refused when the artifact is loaded, before any frame is sent.

This module fixes the interface; the compensator kinds themselves are added here by the
friction-compensation work (README "Friction compensation").
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any, Protocol, runtime_checkable

from eps_rt.errors import ArtifactError


@runtime_checkable
class FrictionCompensator(Protocol):
    """A causal, deterministic compensator stepped once per controller sample."""

    def reset(self) -> None:
        """Forget all internal state (called by the executor's ``reset``)."""

    def step(
        self,
        torque_ref_nm: float,
        torque_nm: float,
        rotor_velocity_radps: float,
        u_lti_nm: float,
    ) -> float:
        """Compensation torque for this sample.

        Parameters
        ----------
        torque_ref_nm : float
            Steering-torque reference, Nm.
        torque_nm : float
            Measured torsion-bar torque, Nm.
        rotor_velocity_radps : float
            Measured rotor velocity, rad/s.
        u_lti_nm : float
            This sample's output of the LTI part, Nm (before limits).

        Returns
        -------
        float
            Additive motor-torque compensation, Nm. Must be finite for finite inputs; the
            executor treats a non-finite result like a non-finite input (safe hold).
        """
        ...


CompensatorFactory = Callable[[Mapping[str, Any], float], FrictionCompensator]

KINDS: dict[str, CompensatorFactory] = {}
"""Registered kinds: ``kind`` -> factory ``(spec, dt_s) -> FrictionCompensator``.

A factory validates its parameters and raises `ArtifactError` naming the bad key."""


def make_compensator(spec: Mapping[str, Any] | None, dt_s: float) -> FrictionCompensator | None:
    """Build the compensator an artifact describes.

    Parameters
    ----------
    spec : mapping or None
        The artifact's ``friction_compensation`` object; None for a pure LTI controller.
    dt_s : float
        Controller sample time, s.

    Returns
    -------
    FrictionCompensator or None
        None when ``spec`` is None.

    Raises
    ------
    ArtifactError
        ``spec`` is not an object with a string ``kind``, the kind is not supported, or its
        parameters are invalid.
    """
    if spec is None:
        return None
    if not isinstance(spec, Mapping):
        raise ArtifactError("friction_compensation must be an object with a 'kind'")
    kind = spec.get("kind")
    if not isinstance(kind, str):
        raise ArtifactError("friction_compensation has no string 'kind'")
    factory = KINDS.get(kind)
    if factory is None:
        known = ", ".join(sorted(KINDS)) or "none yet"
        raise ArtifactError(f"unsupported friction_compensation kind {kind!r} (supported: {known})")
    return factory(spec, dt_s)
