"""--reference specs: profile shapes on the loop grid, CSV files, and one-line errors."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from eps_rt import manoeuvres
from eps_rt.errors import ConfigError
from eps_rt.references import CanReference, Profile, parse_reference

DT = 1e-3


def samples(profile: Profile, n: int, start: int = 0) -> np.ndarray:
    return np.array([profile.at_tick(k) for k in range(start, start + n)])


def test_can_is_the_bus_reference() -> None:
    assert isinstance(parse_reference("can", DT), CanReference)


def test_step_is_the_step_manoeuvre_shape() -> None:
    ref = parse_reference("step", DT)
    r = samples(ref, 3000)
    t_step = manoeuvres.get_manoeuvre("step_1nm").t_step_s
    k_step = round(t_step / DT)
    assert np.all(r[:k_step] == 0.0) and np.all(r[k_step:] == 1.0)
    assert samples(parse_reference("step:-0.5", DT), 3000)[-1] == -0.5


def test_sine_frequency_and_amplitude() -> None:
    r = samples(parse_reference("sine:3:0.8", DT), 2500)
    t = np.arange(2500) * DT
    np.testing.assert_allclose(r, 0.8 * np.sin(2 * math.pi * 3.0 * t), atol=1e-12)


def test_values_are_the_same_across_block_boundaries() -> None:
    ref = parse_reference("sine:7", DT)
    forward = samples(ref, 5000)
    jumpy = np.array([ref.at_tick(k) for k in (4999, 0, 1023, 1024, 2047, 2048)])
    np.testing.assert_array_equal(jumpy, forward[[4999, 0, 1023, 1024, 2047, 2048]])


def test_chirp_sweeps_then_ends_at_zero() -> None:
    ref = parse_reference("chirp:1:10:2", DT)
    r = samples(ref, 3000)
    assert np.all(r[2000:] == 0.0)
    early, late = r[:500], r[1500:2000]               # zero crossings: 2 f per second
    crossings = [np.count_nonzero(np.diff(np.sign(x)) != 0) for x in (early, late)]
    # instantaneous frequency 1 + 4.5 t Hz: about 2.1 Hz mean in the first 0.5 s and
    # 8.9 Hz in 1.5..2 s
    assert 1 <= crossings[0] <= 4
    assert 7 <= crossings[1] <= 11
    assert np.max(np.abs(r)) <= 1.0
    # the documented linear sweep exactly: instantaneous frequency f(t) = 1 + (10 - 1) t / 2 Hz,
    # so the phase is 2 pi (t + 9/4 t^2) (the counts above allow 1..4 and 7..11 crossings,
    # which a sweep reaching 10 Hz at 1 s, or starting at 0 Hz, would also give)
    t = np.arange(2000) * DT
    np.testing.assert_allclose(r[:2000], np.sin(2 * math.pi * (t + 9.0 / 4.0 * t**2)),
                               atol=1e-9)
    amplitude = samples(parse_reference("chirp:1:10:2:0.3", DT), 2000)
    np.testing.assert_allclose(amplitude, 0.3 * r[:2000], atol=1e-12)


def test_manoeuvre_name_uses_the_manoeuvre() -> None:
    ref = parse_reference("sine_3hz", DT)
    t = np.arange(1000) * DT
    np.testing.assert_array_equal(samples(ref, 1000),
                                  manoeuvres.get_manoeuvre("sine_3hz").reference_nm(t))


def test_csv_interpolates_and_holds(tmp_path: Path) -> None:
    path = tmp_path / "ref.csv"
    path.write_text("t_s,torque_nm\n0,0\n0.1,1.0\n0.2,-1.0\n")
    ref = parse_reference(str(path), DT)
    assert ref.at_tick(50) == pytest.approx(0.5)
    assert ref.at_tick(150) == pytest.approx(0.0, abs=1e-12)
    assert ref.at_tick(10_000) == -1.0


@pytest.mark.parametrize(("spec", "message"), [
    ("sine", "give the frequency"),
    ("sine:abc", "frequency 'abc' is not a number"),
    ("sine:600", "frequency 600 Hz outside"),
    ("step:20", "beyond the"),
    ("step:1:2", "too many fields"),
    ("chirp:1:2", "needs F0, F1 and T"),
    ("wobble", "unknown reference 'wobble'"),
    ("missing.csv", "reference file missing.csv"),
    ("", "unknown reference ''"),         # was 'reference file .: Is a directory'
    ("  ", "unknown reference '  '"),
])
def test_bad_specs_are_one_line_errors(spec: str, message: str) -> None:
    with pytest.raises(ConfigError, match=message) as info:
        parse_reference(spec, DT)
    assert "\n" not in str(info.value)


@pytest.mark.parametrize(("text", "message"), [
    ("t,r\n0,0\n0,1\n", "must increase strictly"),
    ("0,0\n0.1\n", "line 2 needs two columns"),
    ("0,0\n0.1,x\n", "line 2 is not numeric"),
    # the line in the file, counting the header, comments and blank lines (it said row 3
    # here, the third data row: the user looked at line 3 and found "0,0")
    ("t_s,torque_nm\n# bench profile\n\n0,0\n1,1\n2,x\n", "line 6 is not numeric: 2,x"),
    ("t_s,torque_nm\n0,0\n1\n", "line 3 needs two columns"),
    # an empty first field is a broken data row, not a header dropped without a word (the
    # profile started at the second row, whose torque was the first one used)
    (",1\n0,0\n1,1\n", "line 1 is not numeric: ,1"),
    ("0,0\n0.1,nan\n", "NaN or inf"),
    ("t,r\n", "no data rows"),
    ("t_s,torque_nm\n0.5,2.0\n", "1 data row; a profile needs at least 2"),
    ("# one sample\n0,1\n", "1 data row; a profile needs at least 2"),
    # beyond the DBC's range only after the minute that Profile samples: refused all the
    # same (it was accepted and its 50 Nm reached the controller from t = 120 s)
    ("0,0\n100,0\n120,50\n", "50 Nm at t = 120 s beyond the"),
    ("0,0\n90,-10.5\n", "-10.5 Nm at t = 90 s beyond the"),
])
def test_bad_csv_files(tmp_path: Path, text: str, message: str) -> None:
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(ConfigError, match=message):
        parse_reference(str(path), DT)


def test_a_fifo_is_refused_not_waited_for(tmp_path: Path) -> None:
    """A FIFO named profile.csv blocked eps-rt run's start-up in open() until something
    wrote to it (SIGTERM was the only way out); now it is a one-line refusal."""
    import os
    import subprocess
    import sys

    fifo = tmp_path / "profile.csv"
    os.mkfifo(fifo)
    out = subprocess.run([sys.executable, "-c", "import sys; from eps_rt.references import "
                          "parse_reference; parse_reference(sys.argv[1], 0.001)", str(fifo)],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 1
    assert out.stderr.strip().splitlines()[-1].endswith(
        f"ConfigError: reference file {fifo}: a device, FIFO or socket, not a regular file")


def test_a_sine_at_the_loops_nyquist_frequency_is_refused() -> None:
    """At 1 kHz, sine:500 samples sin(pi k) = 0 at every tick: a zero reference that looks
    like a sine spec. The bound is open, (0, 500) Hz; 499 Hz is still a sine."""
    with pytest.raises(ConfigError, match=r"frequency 500 Hz outside \(0, 500\) Hz"):
        parse_reference("sine:500", DT)
    assert samples(parse_reference("sine:499", DT), 2)[1] == pytest.approx(
        math.sin(2 * math.pi * 499 * DT))


def test_before_t_0_a_profile_holds_its_value_at_t_0() -> None:
    """The module docstring: before the service is ACTIVE the profile holds r(0). For
    sine:1, r(0) = 0, while the sine itself at -0.25 s (or tick -250) is -1."""
    ref = parse_reference("sine:1", DT)
    assert ref.at(-0.25) == 0.0
    assert ref.at_tick(-250) == 0.0
    assert ref.at_tick(250) == pytest.approx(1.0)


def test_the_default_chirp_sweeps_0_1_to_20_hz_over_20_s() -> None:
    """'chirp' alone (the module docstring): 0.1..20 Hz over 20 s, 1 Nm, then 0. Its phase
    is 2 pi (0.1 t + 0.5 (19.9 / 20) t^2): still sweeping at 15 s, 0 from 20 s."""
    ref = parse_reference("chirp", DT)
    for k in (500, 7_000, 15_000, 19_999):
        t = k * DT
        expected = math.sin(2 * math.pi * (0.1 * t + 0.5 * (19.9 / 20.0) * t * t))
        assert ref.at_tick(k) == pytest.approx(expected, abs=1e-6), k
    assert ref.at_tick(20_000) == 0.0 and ref.at_tick(25_000) == 0.0


@pytest.mark.parametrize("spec", ["chirp:0:500:1", "chirp:600:1:1", "chirp:1:10:0"])
def test_a_chirp_beyond_the_loops_nyquist_frequency_is_refused(spec: str) -> None:
    """Both ends of the sweep must lie below 500 Hz at 1 kHz (above, the loop's samples
    alias), and the sweep must last."""
    with pytest.raises(ConfigError, match=r"need 0 <= F0, F1 < 500 Hz and T > 0 s"):
        parse_reference(spec, DT)
