"""Safety state machine: every transition of the table in eps_rt.safety, codes as in the DBC."""

from __future__ import annotations

import pytest

from eps_rt.codec import load_dbc
from eps_rt.errors import ConfigError
from eps_rt.safety import (
    Fault,
    SafetyConfig,
    SafetyInputs,
    SafetyMonitor,
    State,
    TorqueRamp,
    fault_code,
    parse_faults,
)

CFG = SafetyConfig(stale_ticks=3, timeout_ticks=10, reference_timeout_ticks=50,
                   window_ticks=100, e2e_max_rejects=5, bus_max_errors=3,
                   degraded_recover_ticks=10, recovery="never", recovery_ticks=20)


def fresh(**kw) -> SafetyInputs:
    base = {"torque_age_ticks": 0, "velocity_age_ticks": 0, "reference_age_ticks": 0,
            "reference_valid": True, "input_faults": 0, "rx_rejected": 0}
    base.update(kw)
    return SafetyInputs(**base)


def run(monitor: SafetyMonitor, start: int, n: int, inputs: SafetyInputs,
        ramp_done: bool = True) -> State:
    for k in range(start, start + n):
        monitor.update(k, inputs, ramp_done)
    return monitor.state


def active(config: SafetyConfig = CFG) -> SafetyMonitor:
    m = SafetyMonitor(config)
    assert run(m, 0, 1, fresh()) is State.ACTIVE
    return m


def test_state_and_fault_codes_are_the_dbc_value_tables() -> None:
    db = load_dbc()
    status = db.get_message_by_name("EPS_ControllerStatus")
    states = {int(k): str(v) for k, v in status.get_signal_by_name("State").choices.items()}
    codes = {int(k): str(v) for k, v in status.get_signal_by_name("FaultCode").choices.items()}
    assert states == {s.value: s.name for s in State}
    for fault in Fault:
        if fault:
            assert codes[fault_code(fault)] == fault.name
    assert fault_code(Fault.NONE) == 0 and codes[0] == "NONE"
    assert len(codes) == 1 + sum(1 for f in Fault if f)          # no code without a fault
    assert fault_code(Fault.E2E_ERRORS | Fault.BUS_OFF) == 3        # the lowest bit wins


def test_init_waits_for_every_input_then_activates() -> None:
    m = SafetyMonitor(CFG)
    assert run(m, 0, 50, fresh(velocity_age_ticks=-1)) is State.INIT   # no velocity yet
    assert run(m, 50, 50, fresh(reference_valid=False)) is State.INIT
    assert run(m, 100, 5, fresh(torque_age_ticks=4)) is State.INIT     # stale torque
    assert m.faults == Fault.NONE
    assert run(m, 105, 1, fresh(torque_age_ticks=3)) is State.ACTIVE


def test_stale_sample_degrades_and_recovers_after_clean_cycles() -> None:
    m = active()
    assert run(m, 1, 1, fresh(torque_age_ticks=4)) is State.DEGRADED
    assert m.faults == Fault.SENSOR_TIMEOUT
    assert run(m, 2, 9, fresh()) is State.DEGRADED                     # 9 < 10 clean cycles
    assert run(m, 11, 1, fresh()) is State.ACTIVE
    assert m.faults == Fault.NONE


@pytest.mark.parametrize(("inputs", "fault"), [
    ({"torque_age_ticks": 11}, Fault.SENSOR_TIMEOUT),
    ({"velocity_age_ticks": 11}, Fault.SENSOR_TIMEOUT),
    ({"reference_age_ticks": 51}, Fault.REFERENCE_TIMEOUT),
    ({"reference_valid": False}, Fault.REFERENCE_TIMEOUT),
    ({"input_faults": int(Fault.SHUTDOWN)}, Fault.SHUTDOWN),
])
def test_stop_conditions_go_to_safe_stop(inputs: dict, fault: Fault) -> None:
    m = active()
    previous, state, stop = m.update(1, fresh(**inputs), True)
    assert (previous, state) == (State.ACTIVE, State.SAFE_STOP)
    assert stop == fault and m.first_fault == fault


def test_age_at_the_timeout_is_still_degraded() -> None:
    m = active()
    assert run(m, 1, 1, fresh(torque_age_ticks=10)) is State.DEGRADED


def test_repeated_e2e_rejects_stop_isolated_ones_degrade() -> None:
    m = active()
    for k in range(1, 5):                                   # 4 rejects in the window
        m.update(k, fresh(rx_rejected=1), True)
        assert m.state is State.DEGRADED
    m.update(5, fresh(rx_rejected=1), True)
    assert m.state is State.SAFE_STOP and m.faults & Fault.E2E_ERRORS
    spaced = active()
    for k in range(1, 1000, 101):                            # one per window: never 5
        spaced.update(k, fresh(rx_rejected=1), True)
        run(spaced, k + 1, 15, fresh())
    assert spaced.state is State.ACTIVE


def test_bus_errors_and_full_tx_buffer_stop_after_three() -> None:
    m = active()
    m.update(1, fresh(input_faults=int(Fault.TX_BUFFER_FULL)), True)
    m.update(2, fresh(input_faults=int(Fault.BUS_ERROR)), True)
    assert m.state is State.DEGRADED
    m.update(3, fresh(input_faults=int(Fault.TX_BUFFER_FULL)), True)
    assert m.state is State.SAFE_STOP
    assert m.first_fault == Fault.TX_BUFFER_FULL


def test_bus_off_latches_fault_forever() -> None:
    auto = SafetyConfig(recovery="auto", recovery_ticks=5)
    m = active(auto)
    m.update(1, fresh(input_faults=int(Fault.BUS_OFF)), True)
    assert m.state is State.FAULT
    assert run(m, 2, 5000, fresh()) is State.FAULT
    assert m.first_fault == Fault.BUS_OFF


def test_recovery_never_stays_stopped_auto_rearms_after_clean_period() -> None:
    never = active()
    never.update(1, fresh(torque_age_ticks=11), True)
    assert run(never, 2, 5000, fresh()) is State.SAFE_STOP
    auto = active(SafetyConfig(recovery="auto", recovery_ticks=20))
    auto.update(1, fresh(torque_age_ticks=11), True)
    assert run(auto, 2, 19, fresh()) is State.SAFE_STOP                 # 19 clean cycles
    assert run(auto, 21, 1, fresh()) is State.INIT                      # the 20th re-arms
    assert auto.faults == Fault.NONE and auto.first_fault == Fault.NONE
    assert run(auto, 22, 1, fresh()) is State.ACTIVE
    ramping = active(SafetyConfig(recovery="auto", recovery_ticks=20))
    ramping.update(1, fresh(torque_age_ticks=11), True)
    assert run(ramping, 2, 100, fresh(), ramp_done=False) is State.SAFE_STOP  # not at 0 Nm
    assert run(ramping, 102, 1, fresh()) is State.INIT


def test_shutdown_is_never_recovered() -> None:
    m = active(SafetyConfig(recovery="auto", recovery_ticks=2))
    m.request_stop()
    assert run(m, 1, 100, fresh()) is State.SAFE_STOP
    assert m.faults & Fault.SHUTDOWN and m.shutdown_requested


def test_overruns_stop_only_when_configured() -> None:
    off = active()
    assert run(off, 1, 100, fresh(input_faults=int(Fault.LOOP_OVERRUN))) is State.ACTIVE
    on = active(SafetyConfig(max_consecutive_overruns=3))
    run(on, 1, 2, fresh(input_faults=int(Fault.LOOP_OVERRUN)))
    run(on, 3, 1, fresh())                                    # the run of overruns restarts
    assert run(on, 4, 2, fresh(input_faults=int(Fault.LOOP_OVERRUN))) is State.ACTIVE
    assert run(on, 6, 1, fresh(input_faults=int(Fault.LOOP_OVERRUN))) is State.SAFE_STOP


def test_one_stall_missing_many_deadlines_counts_them_all() -> None:
    """max_consecutive_overruns counts missed deadlines (its documented meaning): one cycle
    that wakes 100 deadlines late (a 100 ms stall) is 100 in a row, not 1."""
    m = active(SafetyConfig(max_consecutive_overruns=5))
    overrun = fresh(input_faults=int(Fault.LOOP_OVERRUN))
    assert run(m, 1, 1, fresh()) is State.ACTIVE
    previous, state, stop = m.update(102, overrun, True)      # deadlines 2..101 missed
    assert (previous, state, stop) == (State.ACTIVE, State.SAFE_STOP, Fault.LOOP_OVERRUN)
    short = active(SafetyConfig(max_consecutive_overruns=5))
    short.update(1, fresh(), True)
    short.update(4, overrun, True)                             # 2 missed
    short.update(7, overrun, True)                             # 2 more: 4 in a row
    assert short.state is State.ACTIVE
    short.update(8, fresh(), True)                             # on time: the run restarts
    short.update(11, overrun, True)
    assert short.state is State.ACTIVE
    short.update(15, overrun, True)                            # 2 + 3 = 5 in a row
    assert short.state is State.SAFE_STOP


def test_ramp_reaches_zero_within_the_ramp_time() -> None:
    ramp = TorqueRamp(torque_limit_nm=4.0, ramp_time_s=0.1, dt_s=1e-3)
    u, steps = 4.0, 0
    while u != 0.0:
        u = ramp.next(u)
        steps += 1
    assert steps == 100                                         # 0.1 s at 1 kHz
    u, steps = -1.0, 0
    while u != 0.0:
        u = ramp.next(u)
        steps += 1
    assert steps == 25


def test_config_validation_names_the_key() -> None:
    with pytest.raises(ConfigError, match=r"safety.stale_ticks = 0"):
        SafetyConfig(stale_ticks=0)
    with pytest.raises(ConfigError, match=r"exceeds safety.timeout_ticks"):
        SafetyConfig(stale_ticks=20, timeout_ticks=10)
    with pytest.raises(ConfigError, match=r"safety.recovery = 'sometimes'"):
        SafetyConfig(recovery="sometimes")
    with pytest.raises(ConfigError, match=r"unknown fault 'gremlins'"):
        parse_faults(["bus_off", "gremlins"], "safety.latch")
    assert parse_faults(["bus_off", "E2E_ERRORS"], "k") == Fault.BUS_OFF | Fault.E2E_ERRORS


def test_the_e2e_window_holds_exactly_the_last_window_ticks_cycles() -> None:
    """window_ticks = 100: at cycle 101 the window is cycles 2..101, so a reject at cycle 1
    has left it (4 in the window: DEGRADED) while one at cycle 2 has not (5: SAFE_STOP)."""
    for first, state in ((1, State.DEGRADED), (2, State.SAFE_STOP)):
        m = active()
        for k in (first, 3, 4, 5):
            m.update(k, fresh(rx_rejected=1), True)
        run(m, 6, 95, fresh())                         # clean cycles 6..100, no re-arm here
        m.update(101, fresh(rx_rejected=1), True)
        assert m.state is state, first


def test_several_rejects_in_one_cycle_count_each() -> None:
    """Five frames rejected within one cycle are five E2E rejects, not one."""
    m = active()
    previous, state, stop = m.update(1, fresh(rx_rejected=5), True)
    assert (previous, state, stop) == (State.ACTIVE, State.SAFE_STOP, Fault.E2E_ERRORS)
    m = active()
    assert run(m, 1, 1, fresh(rx_rejected=4)) is State.DEGRADED


@pytest.mark.parametrize(("inputs", "fault"), [
    ({"torque_age_ticks": -1}, Fault.SENSOR_TIMEOUT),
    ({"velocity_age_ticks": -1}, Fault.SENSOR_TIMEOUT),
    ({"reference_age_ticks": -1}, Fault.REFERENCE_TIMEOUT),
])
def test_a_sample_that_is_gone_after_init_is_a_timeout(inputs: dict, fault: Fault) -> None:
    """Age -1 means no valid sample (eps_rt.core); once ACTIVE that is a stop, as an age
    beyond the timeout is (the parametrised stop test covers only positive ages)."""
    m = active()
    previous, state, stop = m.update(1, fresh(**inputs), True)
    assert (previous, state, stop) == (State.ACTIVE, State.SAFE_STOP, fault)


def test_a_sensor_status_other_than_ok_degrades_and_holds_init() -> None:
    """The module's table: a sensor status not OK is a soft anomaly (DEGRADED, no stop), and
    INIT does not arm on it."""
    status = int(Fault.SENSOR_STATUS)
    m = active()
    previous, state, stop = m.update(1, fresh(input_faults=status), True)
    assert (previous, state, stop) == (State.ACTIVE, State.DEGRADED, 0)
    assert m.faults == Fault.SENSOR_STATUS
    assert run(m, 2, 50, fresh(input_faults=status)) is State.DEGRADED
    assert run(m, 52, 10, fresh()) is State.ACTIVE
    waiting = SafetyMonitor(CFG)
    assert run(waiting, 0, 20, fresh(input_faults=status)) is State.INIT


def test_init_waits_for_a_fresh_reference_too() -> None:
    m = SafetyMonitor(CFG)
    assert run(m, 0, 20, fresh(reference_age_ticks=4)) is State.INIT     # older than stale 3
    assert run(m, 20, 1, fresh(reference_age_ticks=3)) is State.ACTIVE


def test_a_shutdown_seen_once_by_the_io_layer_is_never_recovered() -> None:
    """The table: SAFE_STOP re-arms only when it is "not a shutdown". A SHUTDOWN bit the I/O
    layer reported in one cycle (not request_stop, which raises it every cycle) stays in the
    faults, and no number of clean cycles re-arms on it."""
    m = active(SafetyConfig(recovery="auto", recovery_ticks=2))
    m.update(1, fresh(input_faults=int(Fault.SHUTDOWN)), True)
    assert m.state is State.SAFE_STOP
    assert run(m, 2, 100, fresh()) is State.SAFE_STOP
    assert m.faults == Fault.SHUTDOWN
    # the same clean cycles after a timeout do re-arm: the shutdown is what holds it
    timeout = active(SafetyConfig(recovery="auto", recovery_ticks=2))
    timeout.update(1, fresh(torque_age_ticks=11), True)
    assert run(timeout, 2, 2, fresh()) is State.INIT


def test_first_fault_is_one_bit_the_lowest_of_a_simultaneous_stop() -> None:
    """A torque timeout and a withdrawn reference in one cycle: both are the stop's faults,
    first_fault (FaultCode on CAN) is one of them, SENSOR_TIMEOUT (code 1), the lowest bit,
    as fault_code picks; later faults while stopped join faults, not first_fault."""
    m = active()
    _, state, stop = m.update(1, fresh(torque_age_ticks=11, reference_valid=False), True)
    assert state is State.SAFE_STOP
    assert stop == Fault.SENSOR_TIMEOUT | Fault.REFERENCE_TIMEOUT
    assert m.first_fault == Fault.SENSOR_TIMEOUT
    m.update(2, fresh(input_faults=int(Fault.TX_BUFFER_FULL), rx_rejected=5), True)  # 1 soft
    assert m.faults == Fault.SENSOR_TIMEOUT | Fault.REFERENCE_TIMEOUT | Fault.E2E_ERRORS
    assert m.first_fault == Fault.SENSOR_TIMEOUT


def test_faults_of_a_latched_fault_gather_what_came_after() -> None:
    """In FAULT the monitor keeps its state but records later stop faults (a report names
    what else went wrong); first_fault stays the latching one."""
    m = active()
    m.update(1, fresh(input_faults=int(Fault.BUS_OFF)), True)
    assert m.state is State.FAULT and m.faults == Fault.BUS_OFF
    m.update(2, fresh(torque_age_ticks=11), True)
    assert m.state is State.FAULT
    assert m.faults == Fault.BUS_OFF | Fault.SENSOR_TIMEOUT
    assert m.first_fault == Fault.BUS_OFF


def test_a_stop_from_degraded_reports_the_stop_not_the_soft_anomaly() -> None:
    """faults is what caused the stop (the attribute's docstring): DEGRADED on a sensor status,
    then a withdrawn reference stops: faults is REFERENCE_TIMEOUT alone. A latch from
    SAFE_STOP keeps the stop's faults beside it."""
    m = active()
    m.update(1, fresh(input_faults=int(Fault.SENSOR_STATUS)), True)
    assert m.state is State.DEGRADED and m.faults == Fault.SENSOR_STATUS
    m.update(2, fresh(reference_valid=False), True)
    assert m.state is State.SAFE_STOP and m.faults == Fault.REFERENCE_TIMEOUT
    m.update(3, fresh(input_faults=int(Fault.BUS_OFF)), True)
    assert m.state is State.FAULT
    assert m.faults == Fault.REFERENCE_TIMEOUT | Fault.BUS_OFF


def test_degraded_names_only_the_current_anomaly() -> None:
    """faults in DEGRADED is the current anomalies: a stale torque, then (still degraded) a
    sensor status without the stale torque: SENSOR_STATUS alone."""
    m = active()
    m.update(1, fresh(torque_age_ticks=4), True)
    assert m.faults == Fault.SENSOR_TIMEOUT
    m.update(2, fresh(input_faults=int(Fault.SENSOR_STATUS)), True)
    assert m.state is State.DEGRADED and m.faults == Fault.SENSOR_STATUS


def test_a_stale_rotor_velocity_degrades_as_a_stale_torque_does() -> None:
    m = active()
    previous, state, stop = m.update(1, fresh(velocity_age_ticks=4), True)
    assert (previous, state, stop) == (State.ACTIVE, State.DEGRADED, 0)
    assert m.faults == Fault.SENSOR_TIMEOUT
    assert run(m, 2, 1, fresh(velocity_age_ticks=10)) is State.DEGRADED   # at the timeout


def test_a_reference_at_its_timeout_still_runs_one_beyond_stops() -> None:
    """reference_timeout_ticks = 50: age 50 is no fault (an old reference is not stale in the
    DEGRADED sense, only the sensors are), 51 stops."""
    m = active()
    assert run(m, 1, 1, fresh(reference_age_ticks=50)) is State.ACTIVE and m.faults == 0
    _, state, stop = m.update(2, fresh(reference_age_ticks=51), True)
    assert (state, stop) == (State.SAFE_STOP, Fault.REFERENCE_TIMEOUT)

def test_a_rearm_forgets_the_rejects_and_bus_errors_of_the_stop() -> None:
    """After an automatic re-arm the windows restart. window_ticks = 100, recovery_ticks = 1:
    5 rejects at cycles 1-5 stop; at cycle 101 the first has left the window (4 < 5), the
    cycle is clean and re-arms, and at 103 cycles 4 and 5 are still inside. Three rejects at
    103 are then 3 in the new window (DEGRADED), not 2 + 3 = 5 (SAFE_STOP). Likewise bus
    errors at cycles 1, 50 and 51 (3: a stop), re-armed at 101: an error at 103 is 1
    (DEGRADED), not 3."""
    m = active(SafetyConfig(recovery="auto", recovery_ticks=1))
    for k in range(1, 6):
        m.update(k, fresh(rx_rejected=1), True)
    assert m.state is State.SAFE_STOP
    assert run(m, 6, 95, fresh()) is State.SAFE_STOP              # 2..5 still in the window
    assert run(m, 101, 1, fresh()) is State.INIT
    assert run(m, 102, 1, fresh()) is State.ACTIVE
    _, state, stop = m.update(103, fresh(rx_rejected=3), True)
    assert (state, stop) == (State.DEGRADED, 0)
    bus = active(SafetyConfig(recovery="auto", recovery_ticks=1))
    error = fresh(input_faults=int(Fault.BUS_ERROR))
    for k in (1, 50, 51):
        bus.update(k, error, True)
    assert bus.state is State.SAFE_STOP
    assert run(bus, 52, 49, fresh()) is State.SAFE_STOP
    assert run(bus, 101, 1, fresh()) is State.INIT                # 50, 51 still in the window
    assert run(bus, 102, 1, fresh()) is State.ACTIVE
    _, state, stop = bus.update(103, error, True)
    assert (state, stop) == (State.DEGRADED, 0)


# ---- rules that hand mutations of eps_rt/safety.py showed no test held (helper-66) ---------

def test_degraded_recovers_only_after_the_clean_cycles_in_a_row() -> None:
    """DEGRADED -> ACTIVE takes degraded_recover_ticks (10) anomaly-free cycles: an anomaly
    after 9 of them starts the count again, so 9 + 9 clean cycles around it are still
    DEGRADED and the 10th after it recovers."""
    m = active()
    stale = fresh(torque_age_ticks=4)
    m.update(1, stale, True)
    assert run(m, 2, 9, fresh()) is State.DEGRADED
    m.update(11, stale, True)
    assert run(m, 12, 9, fresh()) is State.DEGRADED
    assert run(m, 21, 1, fresh()) is State.ACTIVE


def _stopped(recovery_ticks: int = 20) -> SafetyMonitor:
    m = active(SafetyConfig(recovery="auto", recovery_ticks=recovery_ticks))
    m.update(1, fresh(torque_age_ticks=11), True)
    assert m.state is State.SAFE_STOP
    return m


def test_a_rearm_needs_the_recovery_ticks_without_a_fault_in_a_row() -> None:
    """SAFE_STOP re-arms after recovery_ticks (20) fault-free cycles: a timeout after 15 of
    them starts the count again (19 clean after it: still stopped, the 20th re-arms), not
    15 + 5."""
    m = _stopped()
    assert run(m, 2, 15, fresh()) is State.SAFE_STOP
    m.update(17, fresh(torque_age_ticks=11), True)
    assert run(m, 18, 19, fresh()) is State.SAFE_STOP
    assert run(m, 37, 1, fresh()) is State.INIT


@pytest.mark.parametrize("anomaly", [{"torque_age_ticks": 5}, {"velocity_age_ticks": 4},
                                     {"input_faults": int(Fault.SENSOR_STATUS)}])
def test_a_soft_anomaly_while_stopped_holds_the_rearm(anomaly: dict) -> None:
    """A cycle is clean for the re-arm only with no anomaly at all: a stale torque or rotor
    velocity, or a sensor status other than OK (each DEGRADED when running, no stop) keeps a
    SAFE_STOP from re-arming however long it lasts (50 cycles > recovery_ticks 20); the
    count starts when it ends."""
    m = _stopped()
    assert run(m, 2, 50, fresh(**anomaly)) is State.SAFE_STOP
    assert run(m, 52, 19, fresh()) is State.SAFE_STOP
    assert run(m, 71, 1, fresh()) is State.INIT


def test_a_latch_while_stopped_keeps_the_first_fault_of_the_stop() -> None:
    """first_fault is the first stop fault since the start or the last re-arm: a withdrawn
    reference stops, then a bus-off latches FAULT; FaultCode stays REFERENCE_TIMEOUT."""
    m = active()
    m.update(1, fresh(reference_valid=False), True)
    m.update(2, fresh(input_faults=int(Fault.BUS_OFF)), True)
    assert m.state is State.FAULT
    assert m.first_fault == Fault.REFERENCE_TIMEOUT


def test_the_rearm_count_starts_at_the_stop_not_in_degraded() -> None:
    """Clean cycles counted in DEGRADED (8 here, towards degraded_recover_ticks) are no part
    of the re-arm's recovery_ticks (20): after the stop 19 clean cycles are still stopped, the
    20th re-arms."""
    m = active(SafetyConfig(recovery="auto", recovery_ticks=20))
    m.update(1, fresh(torque_age_ticks=4), True)
    assert run(m, 2, 8, fresh()) is State.DEGRADED
    m.update(10, fresh(torque_age_ticks=11), True)
    assert m.state is State.SAFE_STOP
    assert run(m, 11, 19, fresh()) is State.SAFE_STOP
    assert run(m, 30, 1, fresh()) is State.INIT


def test_a_forced_stop_never_leaves_a_latched_fault() -> None:
    """FAULT is left only by a restart: force with a fault that is no latch (a stop fault)
    keeps FAULT, and the fault joins the others."""
    m = active()
    m.update(1, fresh(input_faults=int(Fault.BUS_OFF)), True)
    assert m.force(int(Fault.SENSOR_TIMEOUT)) is State.FAULT
    assert m.faults == Fault.BUS_OFF | Fault.SENSOR_TIMEOUT
    assert m.first_fault == Fault.BUS_OFF


@pytest.mark.parametrize("missing", ["torque_age_ticks", "velocity_age_ticks",
                                     "reference_age_ticks"])
def test_init_does_not_arm_on_an_input_it_never_had(missing: str) -> None:
    """Age -1 is no sample yet: INIT waits for it (the table: every input fresh, age <=
    stale_ticks), whichever input it is; with a CAN reference that has not come yet the
    controller would otherwise run on a NaN reference."""
    m = SafetyMonitor(CFG)
    assert run(m, 0, 50, fresh(**{missing: -1})) is State.INIT
    assert m.faults == Fault.NONE


@pytest.mark.parametrize("age", ["torque_age_ticks", "velocity_age_ticks"])
def test_a_sample_at_stale_ticks_is_still_fresh(age: str) -> None:
    """Stale is older than stale_ticks (3): a 3-cycle-old torque or velocity keeps ACTIVE
    with no anomaly; 4 degrades."""
    m = active()
    assert run(m, 1, 20, fresh(**{age: 3})) is State.ACTIVE and m.faults == Fault.NONE
    assert run(m, 21, 1, fresh(**{age: 4})) is State.DEGRADED


def test_a_late_cycle_ramps_by_every_period_since_the_last_one() -> None:
    """TorqueRamp.next(previous, periods): the ramp is wall time, 4 Nm / 0.1 s = 0.04 Nm a
    1 ms period, so 2 periods after 1 Nm it is at 0.92 Nm, 3 after -1 Nm at -0.88 Nm, and a
    command within the periods' steps of 0 reaches 0."""
    ramp = TorqueRamp(torque_limit_nm=4.0, ramp_time_s=0.1, dt_s=1e-3)
    assert ramp.next(1.0, 2) == pytest.approx(0.92, abs=1e-12)
    assert ramp.next(-1.0, 3) == pytest.approx(-0.88, abs=1e-12)
    assert ramp.next(1.0, 1) == pytest.approx(0.96, abs=1e-12)
    assert ramp.next(0.07, 2) == 0.0


@pytest.mark.parametrize("gone", [{"torque_age_ticks": 40}, {"velocity_age_ticks": -1},
                                  {"reference_valid": False}, {"reference_age_ticks": 60}])
def test_a_stop_cause_that_persists_is_no_clean_cycle_for_the_rearm(gone: dict) -> None:
    """While stopped, a sensor still timed out or gone, or the reference still withdrawn or
    timed out, is a fault of the cycle: 50 such cycles (> recovery_ticks 20) do not re-arm
    (which would go to INIT and clear the FaultCode while the cause is still there)."""
    m = _stopped()
    assert run(m, 2, 50, fresh(**gone)) is State.SAFE_STOP
    assert m.first_fault == Fault.SENSOR_TIMEOUT


def test_config_bounds_of_the_ramp_and_the_stale_age() -> None:
    """ramp_time_s must be > 0 (0 would divide the ramp's slope by zero, NaN would make the
    stop a jump); stale_ticks may equal timeout_ticks (the check refuses only 'exceeds')."""
    for bad in (0.0, float("nan")):
        with pytest.raises(ConfigError, match=r"safety.ramp_time_s = .*must be > 0 s"):
            SafetyConfig(ramp_time_s=bad)
    assert SafetyConfig(stale_ticks=10, timeout_ticks=10).stale_ticks == 10


def test_a_shutdown_before_the_loop_armed_stops_at_the_next_update() -> None:
    """request_stop: the next update stops, whatever the inputs, in INIT too (a service
    stopped while waiting for its inputs goes to SAFE_STOP, and so ends)."""
    m = SafetyMonitor(CFG)
    assert run(m, 0, 5, fresh(velocity_age_ticks=-1)) is State.INIT
    m.request_stop()
    _, state, stop = m.update(5, fresh(velocity_age_ticks=-1), True)
    assert (state, stop) == (State.SAFE_STOP, Fault.SHUTDOWN)
