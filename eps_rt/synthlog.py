"""Lockstep logs without a bus: the service's core on a toy plant, logged as the service does.

For tests and benchmarks of replay and report (``scripts/bench_replay.py``): a fresh
:class:`eps_rt.core.ControlCore` is stepped once per cycle against a first-order toy plant
(steering torque follows the motor torque with a lag; rotor velocity is proportional to its
rate), and every cycle is written to ``/eps/cycle`` with the fields and the ``null`` rules of
the service's logger, plus the ``eps_rt`` metadata and the artifact and DBC attachments. The
toy plant is not a model of an EPS (``bench_sim`` has those): it only makes the inputs vary
the way closed-loop signals do, so re-execution has something to reproduce.

The real service's logs come from :mod:`eps_rt.service`; the replay tests use those as well.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from eps_rt.mcaplog import (
    ATTACHMENT_CONTROLLER,
    ATTACHMENT_DBC,
    METADATA_NAME,
    SERVICE_TOPICS,
    LogWriter,
    build_metadata,
    frame_record,
    topics_of,
)


def pi_artifact_bytes(name: str = "toy_pi", *, kp: float = 0.6, ki_per_s: float = 40.0,
                      kd_w: float = 0.002, dt_s: float = 1e-3) -> bytes:
    """A PI controller on the torque error with rotor-velocity damping, as artifact bytes.

    ``u = kp (r - y) + ki x - kd_w w`` with ``x[k+1] = x[k] + dt (r - y)``: one integrator
    state, inputs (torque_ref_nm, torque_nm, rotor_velocity_radps).
    """
    from eps_rt.artifact import artifact_to_dict, dumps_artifact

    doc = artifact_to_dict(name=name, dt_s=dt_s, A=[[1.0]], B=[[dt_s, -dt_s, 0.0]],
                           C=[[ki_per_s]], D=[[kp, -kp, -kd_w]],
                           design={"method": "toy PI for replay tests", "kp": kp,
                                   "ki_per_s": ki_per_s, "kd_w": kd_w})
    return dumps_artifact(doc)


def write_lockstep_log(path: str | Path, artifact_raw: bytes, reference: Callable[[float], float],
                       n_cycles: int, *, events: Sequence[tuple[float, str, str]] = (),
                       config_given: dict[str, Any] | None = None, frames: bool = False,
                       tau_s: float = 0.02, plant_gain: float = 0.8,
                       chunk_size: int = 4 * 1024 * 1024) -> dict[str, Any]:
    """Run the core against the toy plant for ``n_cycles`` and log every cycle.

    Parameters
    ----------
    path : str or Path
        MCAP file to write.
    artifact_raw : bytes
        Controller artifact (validated by ``eps_rt.artifact.parse_artifact``).
    reference : callable(t_s) -> Nm
        Reference torque over the time since start.
    n_cycles : int
        Cycles to run (at the config's rate).
    events : sequence of (t_s, kind, detail)
        Extra ``/eps/event`` records (e.g. manoeuvre markers).
    config_given : dict, optional
        Config values ``section.key -> value`` (``eps_rt.config.load_config``).
    frames : bool
        Also log two ``/can/rx`` frames and one ``/can/tx`` frame per cycle (dummy payloads).
    tau_s, plant_gain : float
        Toy plant: ``tau dy/dt = plant_gain * u - y``.
    chunk_size : int
        MCAP chunk size [bytes]; small values make many chunks (truncation tests), since a
        lockstep run is much faster than the writer's 0.5 s time trigger.

    Returns
    -------
    dict
        ``commands`` (list of float), ``states`` (list of str), ``period_ns``.
    """
    from eps_rt.artifact import parse_artifact
    from eps_rt.config import load_config
    from eps_rt.core import CoreInputs
    from eps_rt.executor import BEHAVIOUR_VERSION
    from eps_rt.replay import build_core
    from eps_rt.resources import dbc_path

    artifact = parse_artifact(artifact_raw)
    config = load_config(config_given or {}, env={})
    core = build_core(config, artifact)
    dt_s, period_ns = config.dt_s, config.period_ns
    t0_ns = 10**12
    y = w = 0.0
    commands: list[float] = []
    states: list[str] = []
    # the service's channels, as its logger declares them (no empty /sim/state: 51dc647)
    with LogWriter(path, topics_of(SERVICE_TOPICS), chunk_size=chunk_size) as log:
        log.add_metadata(METADATA_NAME, build_metadata(
            config.as_dict(), controller_name=artifact.name, controller_sha256=artifact.sha256,
            executor_behaviour=BEHAVIOUR_VERSION,
            extra={"source": "eps_rt.synthlog (toy plant, lockstep)"}))
        log.add_attachment(ATTACHMENT_CONTROLLER, "application/json", artifact_raw)
        log.add_attachment(ATTACHMENT_DBC, "text/plain",  # the DBC the config sends with
                           Path(config["service.dbc"] or dbc_path()).read_bytes())
        pending = sorted(events)
        for k in range(n_cycles):
            t = k * dt_s
            t_ns = t0_ns + k * period_ns
            while pending and pending[0][0] <= t:
                te, kind, detail = pending.pop(0)
                log.write("/eps/event", t_ns, {"t": te, "cycle": k, "kind": kind,
                                               "detail": detail, "state": core.state.name})
            r = float(reference(t))
            age = 0 if k > 0 else -1
            inputs = CoreInputs(r, y if k else math.nan, w if k else math.nan, age, age, 0,
                                True, 0, 0)
            previous = core.state
            out = core.step(k, inputs)
            if out.state != previous:
                log.write("/eps/event", t_ns, {"t": t, "cycle": k, "kind": "state",
                                               "detail": f"{previous.name} -> {out.state.name}",
                                               "state": out.state.name})
            u = out.motor_torque_cmd_nm
            if frames:
                for fid in (0xA0, 0xA1):
                    log.write("/can/rx", t_ns, frame_record(t_ns * 1e-9, fid, bytes(4)))
                log.write("/can/tx", t_ns, frame_record(t_ns * 1e-9, 0xA4, bytes(4)))
            log.write("/eps/cycle", t_ns, {
                "cycle": k, "t": t, "lateness_us": 1.0 + (k * 7919 % 97) / 10.0,
                "compute_us": 30.0 + (k * 104729 % 53) / 10.0,
                "torque_ref_nm": r, "torque_nm": inputs.torque_nm if k else None,
                "rotor_velocity_radps": inputs.rotor_velocity_radps if k else None,
                "torque_age_ticks": age if age >= 0 else None,
                "velocity_age_ticks": age if age >= 0 else None, "reference_age_ticks": 0,
                "reference_valid": True, "input_faults": 0, "rx_rejected": 0,
                "controller_torque_nm": (out.controller_torque_nm
                                         if math.isfinite(out.controller_torque_nm) else None),
                "motor_torque_cmd_nm": u, "control_active": out.control_active,
                "state": out.state.name, "faults": out.faults, "overruns": 0, "log_drops": 0})
            commands.append(u)
            states.append(out.state.name)
            dy = (plant_gain * u - y) / tau_s * dt_s
            y += dy
            w = 2.0 * dy / dt_s
    return {"commands": commands, "states": states, "period_ns": period_ns}
