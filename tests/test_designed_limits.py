"""The command limits an artifact was designed at (design.loop_limits) in the service.

`eps-design build` records its design file's [loop] limits in the artifact; the design
toolchain's simulations run at them. The service takes them where its config leaves a limit
at the default, keeps an explicit setting, and warns when that setting is above the designed
one. Before, an artifact built for a 3 Nm motor ran at the 4 Nm default without a word.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from eps_rt.artifact import designed_limits, load_artifact, resolve_artifact_path
from eps_rt.cli import main
from eps_rt.config import load_config, take_designed_limits
from eps_rt.errors import ArtifactError, ConfigError


def _artifact(tmp_path: Path, loop_limits, name: str = "pid3.json") -> Path:
    doc = json.loads(resolve_artifact_path("pid").read_text())
    if loop_limits is not None:
        doc["design"]["loop_limits"] = loop_limits
    path = tmp_path / name
    path.write_text(json.dumps(doc))
    return path


def _print_config(capsys, *argv: str) -> tuple[dict, str]:
    assert main(["run", *argv, "--print-config"]) == 0
    out, err = capsys.readouterr()
    return json.loads(out), err


def test_the_committed_artifacts_record_no_limits_and_keep_the_defaults() -> None:
    artifact = load_artifact("hinf_modified")
    assert designed_limits(artifact.design, artifact.source) == {}
    config = load_config({}, env={})
    taken, warnings = take_designed_limits(config, {}, "hinf_modified")
    assert taken.values == config.values and warnings == []


def test_a_run_takes_the_designed_limits_where_the_config_gives_none(tmp_path, capsys,
                                                                     monkeypatch) -> None:
    monkeypatch.delenv("EPS_RT_CONFIG", raising=False)
    path = _artifact(tmp_path, {"torque_limit_nm": 3.0, "rate_limit_nm_per_s": 800})
    printed, err = _print_config(capsys, "--controller", str(path))
    assert printed["limits"] == {"torque_limit_nm": 3.0, "rate_limit_nm_per_s": 800.0}
    assert err == ""
    artifact = load_artifact(path)
    taken, _ = take_designed_limits(load_config({}, env={}),
                                    designed_limits(artifact.design), "pid (F)")
    assert taken.sources["limits.torque_limit_nm"] == "artifact pid (F), design.loop_limits"
    assert taken.sources["service.rate_hz"] == "default"


def test_only_the_recorded_limit_is_taken(tmp_path, capsys, monkeypatch) -> None:
    monkeypatch.delenv("EPS_RT_CONFIG", raising=False)
    path = _artifact(tmp_path, {"rate_limit_nm_per_s": 500.0})
    printed, _ = _print_config(capsys, "--controller", str(path))
    assert printed["limits"] == {"torque_limit_nm": 4.0, "rate_limit_nm_per_s": 500.0}


def test_an_explicit_limit_wins_and_one_above_the_design_is_warned(tmp_path, capsys,
                                                                   monkeypatch) -> None:
    monkeypatch.delenv("EPS_RT_CONFIG", raising=False)
    path = _artifact(tmp_path, {"torque_limit_nm": 3.0, "rate_limit_nm_per_s": 800.0})
    printed, err = _print_config(capsys, "--controller", str(path), "--torque-limit", "4",
                                 "--rate-limit", "600")
    assert printed["limits"] == {"torque_limit_nm": 4.0, "rate_limit_nm_per_s": 600.0}
    # above the design: warned, once, naming the key, its source, both values and the file;
    # below it (600 < 800 Nm/s): the bench's own, safer setting, no warning
    assert err.splitlines() == [
        f"warning: limits.torque_limit_nm = 4 Nm (from flag) is above the 3 Nm that pid "
        f"({path}) was designed and checked at (its design.loop_limits)"]
    config_file = tmp_path / "bench.toml"
    config_file.write_text("[limits]\nrate_limit_nm_per_s = 900.0\n")
    printed, err = _print_config(capsys, "--controller", str(path), "--config",
                                 str(config_file))
    assert printed["limits"] == {"torque_limit_nm": 3.0, "rate_limit_nm_per_s": 900.0}
    assert f"rate_limit_nm_per_s = 900 Nm/s (from file {config_file})" in err


def test_a_designed_limit_is_checked_as_a_configured_one(tmp_path) -> None:
    # a designed limit is checked as a configured one: a design for 0.0005 Nm (below one
    # 1 mNm step of MotorTorqueRequest) cannot be sent
    artifact = load_artifact(_artifact(tmp_path, {"torque_limit_nm": 0.0005}))
    with pytest.raises(ConfigError, match=r"limits.torque_limit_nm = 0\.0005 \(from artifact "
                                          r"pid \(F\), design.loop_limits\): below one step"):
        take_designed_limits(load_config({}, env={}), designed_limits(artifact.design),
                             "pid (F)")


@pytest.mark.parametrize("record, why", [
    ([3.0], "design.loop_limits must be an object of torque_limit_nm and "
            "rate_limit_nm_per_s"),
    ({"torque_limit": 3.0}, "design.loop_limits: unknown key(s) torque_limit (known: "
                            "torque_limit_nm, rate_limit_nm_per_s)"),
    ({"torque_limit_nm": -3.0}, "design.loop_limits.torque_limit_nm = -3.0: must be a "
                                "positive, finite number"),
    ({"torque_limit_nm": True}, "design.loop_limits.torque_limit_nm = True: must be"),
    ({"rate_limit_nm_per_s": "800"}, "design.loop_limits.rate_limit_nm_per_s = '800': must"),
    # as A[0][0] or dt of 401 digits are refused (e04a89a): not a line of 401 digits
    ({"rate_limit_nm_per_s": 10 ** 400}, "design.loop_limits.rate_limit_nm_per_s = an integer "
                                         "of 401 digits, beyond the float64 range"),
])
def test_a_bad_limits_record_refuses_the_artifact(tmp_path, capsys, monkeypatch, record,
                                                  why) -> None:
    monkeypatch.delenv("EPS_RT_CONFIG", raising=False)
    path = _artifact(tmp_path, record)
    with pytest.raises(ArtifactError) as caught:
        load_artifact(path)
    assert str(caught.value).startswith(f"{path}: {why}")
    assert main(["run", "--controller", str(path), "--print-config"]) == 1
    out, err = capsys.readouterr()
    assert out == "" and len(err.strip().splitlines()) == 1 and why in err
    assert len(err) < 300


def test_the_demo_runs_at_the_designed_limits(tmp_path) -> None:
    from eps_rt.demo import run_demo
    from eps_rt.logread import read_log

    path = _artifact(tmp_path, {"torque_limit_nm": 3.5, "rate_limit_nm_per_s": 700.0})
    said: list[str] = []
    result = run_demo(tmp_path / "demo", controller=str(path), manoeuvres=["step_1nm"],
                      progress=said.append)
    log = read_log(result.log_path)
    assert log.config["limits"] == {"torque_limit_nm": 3.5, "rate_limit_nm_per_s": 700.0}
    assert not [line for line in said if line.startswith("warning")]


def test_a_designed_rate_limit_too_low_for_the_ramp_is_refused_naming_the_artifact(
        tmp_path, capsys, monkeypatch) -> None:
    # 4 Nm (default) over the 0.1 s default ramp needs 40 Nm/s; a design at 20 Nm/s made the
    # refusal 'safety.ramp_time_s = 0.1 s (from default) needs 40 Nm/s, above
    # limits.rate_limit_nm_per_s = 20': neither value set by the user, and nothing said the
    # 20 came from the artifact
    monkeypatch.delenv("EPS_RT_CONFIG", raising=False)
    path = _artifact(tmp_path, {"rate_limit_nm_per_s": 20.0})
    assert main(["run", "--controller", str(path), "--print-config"]) == 1
    out, err = capsys.readouterr()
    assert out == ""
    assert err.splitlines() == [
        f"error: safety.ramp_time_s = 0.1 s (from default) needs 40 Nm/s, above "
        f"limits.rate_limit_nm_per_s = 20 (from artifact pid ({path}), design.loop_limits)"]
    # a rate limit from a flag says so too
    assert main(["run", "--rate-limit", "10", "--print-config"]) == 1
    assert capsys.readouterr().err.splitlines() == [
        "error: safety.ramp_time_s = 0.1 s (from default) needs 40 Nm/s, above "
        "limits.rate_limit_nm_per_s = 10 (from flag)"]


def test_an_artifact_never_raises_a_limit_above_the_default_by_itself(tmp_path, capsys,
                                                                     monkeypatch) -> None:
    # helper-63's review: a design for 10 Nm and 5000 Nm/s ran at them with no word, where
    # the service had capped every controller at its 4 Nm and 1000 Nm/s defaults
    monkeypatch.delenv("EPS_RT_CONFIG", raising=False)
    path = _artifact(tmp_path, {"torque_limit_nm": 10.0, "rate_limit_nm_per_s": 500.0})
    printed, err = _print_config(capsys, "--controller", str(path))
    assert printed["limits"] == {"torque_limit_nm": 4.0, "rate_limit_nm_per_s": 500.0}
    assert err.splitlines() == [
        f"warning: pid ({path}) was designed at limits.torque_limit_nm = 10 Nm (its "
        f"design.loop_limits), above the service's default 4 Nm, which holds: set "
        f"limits.torque_limit_nm to run it as designed"]
    # set, it runs as designed, with no warning
    printed, err = _print_config(capsys, "--controller", str(path), "--torque-limit", "10")
    assert printed["limits"]["torque_limit_nm"] == 10.0 and err == ""
