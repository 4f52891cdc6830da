"""Which executor behaviour recorded a log, and what that says of a replay that differs.

A log's metadata ``executor.behaviour`` (:func:`eps_rt.mcaplog.build_metadata`) is the
:data:`eps_rt.executor.BEHAVIOUR_VERSION` of the eps-rt that wrote it. Re-executed with
another behaviour, the same artifact on the same inputs need not give the same commands:
:func:`behaviour_note` is the line ``eps-rt replay`` prints beside such a difference.
"""

from __future__ import annotations

from eps_rt.errors import LogError
from eps_rt.logread import EpsLog

ACTIVATION = "from the first activation"
"""A behaviour change in the bumpless start: commands differ from the first activation on."""
LATE_RAMP = "only in a stop ramp whose cycles ran late (missed deadlines)"
"""A behaviour change in the stop ramp after missed deadlines: nowhere else."""

BEHAVIOUR_KEY = "executor.behaviour"
"""Metadata key of the executor behaviour that recorded a log (`eps_rt.mcaplog.build_metadata`)."""

BEHAVIOURS: dict[int, tuple[str, str, str]] = {
    1: ("be80008", "be80008's bumpless start, solved at each reset", ACTIVATION),
    2: ("675c87a", "675c87a's bumpless start, a map computed when built", ACTIVATION),
    3: ("5cabd8b", "5cabd8b's at-rest bumpless start", ACTIVATION),
    4: ("d72072a", "d72072a's least-squares bumpless start", ACTIVATION),
    5: ("0a7489a", "the stop ramp counted in loop periods", LATE_RAMP),
}
"""Each value of :data:`eps_rt.executor.BEHAVIOUR_VERSION`: the commit that introduced it, a
few words (the constant's docstring says more) and where its commands differ from the one
before (:data:`ACTIVATION` or :data:`LATE_RAMP`)."""


UNLOGGED_UP_TO = 4
"""The behaviour when logs began to name it: a log without the key was recorded by 1 to this."""


def log_behaviour(log: EpsLog) -> int | None:
    """The executor behaviour the log names (metadata ``executor.behaviour``); None if absent.

    Raises
    ------
    LogError
        The value is not a positive integer.
    """
    text = log.info.get(BEHAVIOUR_KEY)
    if text is None:
        return None
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise LogError(f"{log.path}: metadata {BEHAVIOUR_KEY!r} is {text!r}, not an executor "
                       f"behaviour (a positive integer)")
    return value


def _behaviour_name(value: int) -> str:
    return BEHAVIOURS[value][1] if value in BEHAVIOURS else "unknown here: a newer executor"


def _where_differs(older: int, newer: int, first_activation: int) -> str:
    """Where commands of behaviour ``older`` and ``newer`` differ (an unknown one: anywhere
    from the first activation)."""
    low, high = min(older, newer), max(older, newer)
    scopes = {BEHAVIOURS[v][2] if v in BEHAVIOURS else ACTIVATION
              for v in range(low + 1, high + 1)}
    if scopes == {LATE_RAMP}:
        return LATE_RAMP
    return f"from the first activation (cycle {first_activation}) on"


def behaviour_note(logged: int | None, running: int, *, first_difference: int | None,
                   first_activation: int | None,
                   late_ramp: bool | None = None) -> str | None:
    """One line on what the log's executor behaviour says of a re-execution; None if nothing.

    Parameters
    ----------
    logged : int or None
        The log's behaviour (:func:`log_behaviour`); None for a log from before it was logged.
    running : int
        The running executor's (:data:`eps_rt.executor.BEHAVIOUR_VERSION`).
    first_difference : int or None
        Cycle of the first differing output; None when every output was reproduced.
    first_activation : int or None
        Cycle at which the replayed core first armed the executor (its bumpless start, where
        behaviours 1-4 act); None if it never did.
    late_ramp : bool or None
        Whether the first difference is at a stop-ramp cycle that ran after missed deadlines
        (where behaviour 5 acts, :data:`LATE_RAMP`); None if not known. A change that acts
        only there does not explain a difference anywhere else (a lockstep log, say).
    """
    if logged == running:
        if first_difference is None:
            return None
        return (f"the log was recorded by executor behaviour {running}, the one this replay "
                f"runs: the executor's numbers do not explain the difference")
    running_text = f"this replay runs {running} ({_behaviour_name(running)})"
    if first_difference is None:
        if logged is None:
            return None
        return (f"the log was recorded by executor behaviour {logged} "
                f"({_behaviour_name(logged)}), {running_text}: on this log both gave the "
                f"same commands")
    if logged is None:
        recorded = (f"the log names no executor behaviour (written before eps-rt logged it, "
                    f"by one of 1-{UNLOGGED_UP_TO}); {running_text}")
    else:
        recorded = (f"the log was recorded by executor behaviour {logged} "
                    f"({_behaviour_name(logged)}), {running_text}")
    if first_activation is None:
        return (f"{recorded}, but the executor never ran on this log (no activation), so "
                f"that does not explain the difference")
    if first_difference < first_activation:
        return (f"{recorded}, but the first difference (cycle {first_difference}) comes "
                f"before the first activation (cycle {first_activation}), so that does not "
                f"explain it")
    not_late = (f"the first difference (cycle {first_difference}) is not in a stop ramp "
                f"whose cycles ran late")
    if logged is not None:
        where = _where_differs(logged, running, first_activation)
        if where == LATE_RAMP and late_ramp is False:
            return (f"{recorded}, but those differ {LATE_RAMP} and {not_late}, so that does "
                    f"not explain it")
        return f"{recorded}: commands are expected to differ {where}"
    # a log from before the key: by any of 1..UNLOGGED_UP_TO
    newest = _where_differs(UNLOGGED_UP_TO, running, first_activation)
    oldest = _where_differs(1, running, first_activation)
    if newest == LATE_RAMP and late_ramp is False:
        newest = f"that does not explain it ({not_late})"
    if newest == oldest:
        return f"{recorded}: commands are expected to differ {newest}"
    if running <= UNLOGGED_UP_TO:
        return (f"{recorded}: if it was recorded before {BEHAVIOURS[running][0]}, commands are "
                f"expected to differ {oldest}")
    return (f"{recorded}: if it was recorded before {BEHAVIOURS[UNLOGGED_UP_TO][0]}, commands "
            f"are expected to differ {oldest}; if by {UNLOGGED_UP_TO}, {newest}")
