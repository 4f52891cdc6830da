"""The shipped compensator (``hinf_modified_fc``'s ``friction_compensation``) within its
limits for any input, and the executor's command with it within the service's limits.

``tests/test_friction.py`` checks hand-written specs; this one takes the committed artifact's
own numbers (Coulomb feed-forward with reversal guard and friction-level estimator), so a
rebuilt compensator is covered as it ships.
"""

from __future__ import annotations

import math

from hypothesis import given, settings
from hypothesis import strategies as st

from eps_rt.artifact import load_artifact
from eps_rt.executor import ControllerExecutor
from eps_rt.friction import make_compensator

ARTIFACT = load_artifact("hinf_modified_fc")
SPEC = ARTIFACT.friction_compensation
TORQUE_LIMIT_NM, RATE_LIMIT_NM_PER_S = 4.0, 1000.0  # the service's defaults

anything = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.floats(-1e4, 1e4),
                     st.floats(-30.0, 30.0), st.sampled_from([0.0, -0.0, 1e308, -1e308]))


@settings(max_examples=80, deadline=None)
@given(st.lists(st.tuples(anything, anything, anything, anything), min_size=1, max_size=60))
def test_the_shipped_compensator_stays_within_its_own_bounds(inputs) -> None:
    comp = make_compensator(SPEC, ARTIFACT.dt_s)
    limit, step = SPEC["limit_nm"], SPEC["rate_limit_nm_per_s"] * ARTIFACT.dt_s
    previous = 0.0
    for r, t, w, u in inputs:
        f = comp.step(r, t, w, u)
        if math.isnan(f):  # a non-finite input: the executor's safe hold
            continue
        assert -limit <= f <= limit
        assert abs(f - previous) <= step * (1 + 1e-12)
        previous = f
        assert 0.0 <= comp.guard.level <= 1.0 and 0.0 <= comp.estimator.level <= 1.0


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(anything, anything, anything), min_size=1, max_size=60))
def test_the_command_with_the_shipped_compensator_stays_within_the_service_limits(inputs
                                                                                 ) -> None:
    ex = ControllerExecutor(ARTIFACT, torque_limit_nm=TORQUE_LIMIT_NM,
                            rate_limit_nm_per_s=RATE_LIMIT_NM_PER_S)
    ex.reset(0.0, 0.0, 0.0, 0.0)
    step = RATE_LIMIT_NM_PER_S * ARTIFACT.dt_s
    previous = 0.0
    for r, t, w in inputs:
        u = ex.step(r, t, w)
        assert -TORQUE_LIMIT_NM <= u <= TORQUE_LIMIT_NM
        assert abs(u - previous) <= step * (1 + 1e-12)
        previous = u
