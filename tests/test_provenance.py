"""The replay line on a log's executor behaviour, for the cases a real log here cannot show
(a newer executor, one that never ran, a behaviour after the first logged one); the logged
cases are in test_replay.py."""

from __future__ import annotations

from eps_rt.provenance import UNLOGGED_UP_TO, behaviour_note


def test_a_log_of_a_newer_executor_is_named_unknown() -> None:
    note = behaviour_note(9, 4, first_difference=120, first_activation=3)
    assert note == ("the log was recorded by executor behaviour 9 (unknown here: a newer "
                    "executor), this replay runs 4 (d72072a's least-squares bumpless start): "
                    "commands are expected to differ from the first activation (cycle 3) on")


def test_an_executor_that_never_ran_explains_nothing() -> None:
    note = behaviour_note(3, 4, first_difference=50, first_activation=None)
    assert note.endswith(", but the executor never ran on this log (no activation), so that "
                         "does not explain the difference")


def test_a_log_without_the_key_predates_every_later_behaviour() -> None:
    """Once the running behaviour is past the one of the first logs that named it, a log
    without the key is older for certain: no 'if'."""
    running = UNLOGGED_UP_TO + 1
    note = behaviour_note(None, running, first_difference=10, first_activation=0)
    assert note.startswith(f"the log names no executor behaviour (written before eps-rt "
                           f"logged it, by one of 1-{UNLOGGED_UP_TO}); this replay runs "
                           f"{running} (unknown here")
    assert note.endswith("): commands are expected to differ from the first activation "
                         "(cycle 0) on")
    assert behaviour_note(None, running, first_difference=None, first_activation=0) is None
