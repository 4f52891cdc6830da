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
                           f"{running} (the stop ramp counted in loop periods)")
    assert note.endswith(f": if it was recorded before d72072a, commands are expected to "
                         f"differ from the first activation (cycle 0) on; if by "
                         f"{UNLOGGED_UP_TO}, only in a stop ramp whose cycles ran late "
                         f"(missed deadlines)")
    assert behaviour_note(None, running, first_difference=None, first_activation=0) is None


def test_a_late_ramp_change_explains_only_a_difference_in_a_late_stop_ramp() -> None:
    """Behaviour 5 changed commands only in a stop ramp whose cycles ran after missed
    deadlines: a behaviour-4 log differing at an ACTIVE cycle (or in a lockstep log) is not
    explained by it, one differing at such a ramp cycle is."""
    expected = ("the log was recorded by executor behaviour 4 (d72072a's least-squares "
                "bumpless start), this replay runs 5 (the stop ramp counted in loop periods)")
    late = behaviour_note(4, 5, first_difference=900, first_activation=1, late_ramp=True)
    assert late == (f"{expected}: commands are expected to differ only in a stop ramp whose "
                    f"cycles ran late (missed deadlines)")
    elsewhere = behaviour_note(4, 5, first_difference=500, first_activation=1,
                               late_ramp=False)
    assert elsewhere == (f"{expected}, but those differ only in a stop ramp whose cycles ran "
                         f"late (missed deadlines) and the first difference (cycle 500) is "
                         f"not in a stop ramp whose cycles ran late, so that does not "
                         f"explain it")
    # a change in the bumpless start explains a difference anywhere after the activation
    assert behaviour_note(3, 5, first_difference=500, first_activation=1,
                          late_ramp=False).endswith(
        ": commands are expected to differ from the first activation (cycle 1) on")
    unlogged = behaviour_note(None, 5, first_difference=500, first_activation=1,
                              late_ramp=False)
    assert unlogged.endswith(": if it was recorded before d72072a, commands are expected to "
                             "differ from the first activation (cycle 1) on; if by 4, that "
                             "does not explain it (the first difference (cycle 500) is not "
                             "in a stop ramp whose cycles ran late)")


def test_only_logs_whose_commands_an_executor_computed_name_a_behaviour(tmp_path) -> None:
    """The service's log names the executor behaviour that computed its commands; a log of
    `eps-rt hil` (the reference and the frames another process answered) and one converted
    from a candump file name none: no executor ran in the process that wrote them."""
    from eps_rt.artifact import load_artifact
    from eps_rt.config import load_config
    from eps_rt.convert import convert_log
    from eps_rt.executor import BEHAVIOUR_VERSION
    from eps_rt.hil import open_hil_log
    from eps_rt.logger import open_log
    from eps_rt.logread import read_log
    from eps_rt.provenance import BEHAVIOUR_KEY

    service, hil = tmp_path / "service.mcap", tmp_path / "hil.mcap"
    for path, client in ((service, open_log(load_config({}, env={}),
                                            load_artifact("hinf_modified"), str(service))),
                         (hil, open_hil_log(hil, "step_1nm", {}))):
        assert client.close() == 0, path
    dump = tmp_path / "bus.log"
    dump.write_text("(1.000000) vcan0 0A0#00112233\n")
    convert_log(dump, tmp_path / "converted.mcap")
    assert read_log(service).info[BEHAVIOUR_KEY] == str(BEHAVIOUR_VERSION)
    for path in (hil, tmp_path / "converted.mcap"):
        assert BEHAVIOUR_KEY not in read_log(path, require_eps_rt=False).info, path


def test_the_readme_quotes_the_lines_replay_prints() -> None:
    """README's replay section quotes the provenance lines of the running behaviour; after
    behaviour 5 (0a7489a) it still said 'this replay runs 4 (d72072a's ...)' and 'every
    change so far is in the bumpless start'."""
    from pathlib import Path

    from eps_rt.executor import BEHAVIOUR_VERSION

    readme = Path(__file__).resolve().parent.parent / "README.md"
    text = " ".join(readme.read_text().split())          # a quote wraps over lines
    v = BEHAVIOUR_VERSION
    assert behaviour_note(3, v, first_difference=9, first_activation=0) in text
    late = behaviour_note(4, v, first_difference=900, first_activation=0, late_ramp=True)
    assert late.split("): ", 1)[1] in text               # after the 'runs 5 (...)' part
    elsewhere = behaviour_note(4, v, first_difference=9, first_activation=0,
                               late_ramp=False).replace("(cycle 9)", "(cycle N)")
    assert elsewhere.split("periods), ", 1)[1] in text
    unlogged = behaviour_note(None, v, first_difference=9, first_activation=0, late_ramp=True)
    assert unlogged.split("; if by", 1)[0] in text


def test_a_difference_at_the_activation_cycle_itself_is_explained() -> None:
    """The bumpless start acts at the first activation: a first difference at that very
    cycle is where behaviours 3 and 4 differ, not 'before the first activation'; one cycle
    earlier is."""
    note = behaviour_note(3, 4, first_difference=7, first_activation=7)
    assert note.endswith(": commands are expected to differ from the first activation "
                         "(cycle 7) on")
    note = behaviour_note(3, 4, first_difference=6, first_activation=7)
    assert note.endswith("but the first difference (cycle 6) comes before the first "
                         "activation (cycle 7), so that does not explain it")
