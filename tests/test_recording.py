"""Measured recordings: column specs, CSV reading, the tare, the motion table.

Every bad input must give one line naming the offending item; the tare and the motion
table are checked on synthetic data whose offset and corners are known by construction.
"""
from __future__ import annotations

import numpy as np
import pytest

from needle_dolfinx.inputs.recording import (MOTION_NOISE_FACTOR, RecordingError, SpecError, denoised_displacement,
                                      displacement_noise, motion_samples, parse_columns, read_recording, tare)


# -- column specs ---------------------------------------------------------------------------
def test_spec_scales_signs_and_whitespace():
    spec = parse_columns(" t = time*1e-6 , depth=pz * 1e-3,force=- fz*1e-3 ")
    assert [(i.key, i.column, i.scale) for i in spec.values()] == [
        ("t", "time", 1e-6), ("depth", "pz", 1e-3), ("force", "fz", -1e-3)]
    spec = parse_columns("t=s,depth=x,force=-Fz")
    assert (spec["t"].scale, spec["force"].scale, spec["force"].column) == (1.0, -1.0, "Fz")
    assert parse_columns("t=a,depth=b*-2", required=("t", "depth"))["depth"].scale == -2.0
    assert parse_columns("t=Time (s),depth=z (mm)*1e-3,force=F")["depth"].column == "z (mm)"


@pytest.mark.parametrize("text, words", [
    ("t=a,depth=b,force=c,x=d", ["unknown key 'x'"]),
    ("t=a,depth=b,t=c,force=d", ["'t' given twice"]),
    ("t=a,depth=b", ["missing key 'force'"]),
    ("t=a,depth=b*mm,force=c", ["scale 'mm'", "'depth'"]),
    ("t=a,depth=b*0,force=c", ["scale of 'depth'", "non-zero"]),
    ("t=a,depth=b,force=c*inf", ["scale of 'force'", "finite"]),
    ("t=a,depth=*2,force=c", ["no column name for 'depth'"]),
    ("t=a,depth,force=c", ["'depth'", "KEY=COL"]),
    ("t=a,,depth=b,force=c", ["empty item"]),
    ("", ["empty"]),
])
def test_spec_errors_one_line_naming_the_item(text, words):
    with pytest.raises(SpecError) as e:
        parse_columns(text)
    msg = str(e.value)
    assert "\n" not in msg
    for w in words:
        assert w in msg, msg
    assert isinstance(e.value, ValueError)


# -- reading ----------------------------------------------------------------------------------
SPEC = "t=time*1e-3,depth=pos*1e-3,force=-f"


def _write(path, text):
    path.write_text(text)
    return path


def test_read_csv_units_comments_and_ignored_columns(tmp_path):
    p = _write(tmp_path / "r.csv", "# a comment\n\ntime,pos,f,note\n0,0,-0.5,start\n"
               "10,0.5,-0.25,x\n# mid comment\n25,1.5,1e-3,\n")
    rec = read_recording(p, SPEC)
    np.testing.assert_array_equal(rec.t, [0.0, 0.01, 0.025])
    np.testing.assert_array_equal(rec.depth, [0.0, 5e-4, 1.5e-3])
    np.testing.assert_array_equal(rec.force, [0.5, 0.25, -1e-3])
    np.testing.assert_array_equal(rec.lines, [4, 5, 7])


def test_read_quoted_header_and_fields(tmp_path):
    p = _write(tmp_path / "r.csv", '"time","pos","f","note, free"\n"0","1",2,"a, b"\n1,2,3,c\n')
    rec = read_recording(p, SPEC)
    np.testing.assert_array_equal(rec.force, [-2.0, -3.0])


@pytest.mark.parametrize("delim", [";", "\t"])
def test_read_semicolon_and_tab_with_decimal_comma(tmp_path, delim):
    rows = ["time", "pos", "f"], ["0", "0,5", "-1,25"], ["2", "1", "-2"]
    p = _write(tmp_path / "r.csv", "\n".join(delim.join(r) for r in rows) + "\n")
    rec = read_recording(p, SPEC)
    np.testing.assert_allclose(rec.depth, [5e-4, 1e-3])
    np.testing.assert_allclose(rec.force, [1.25, 2.0])


@pytest.mark.parametrize("body, words", [
    ("time,pos,g\n0,0,1\n1,1,2\n", ["column 'f'", "not in the header", "'g'"]),
    ("time,pos,f\n0,0,1\n1,abc,2\n", ["line 3", "'pos'", "'abc'", "not a number"]),
    ("time,pos,f\n0,0,1\n1,1,nan\n2,2,2\n", ["line 3", "NaN"]),
    ("time,pos,f\n0,0,1\n1,1,\n", ["line 3", "no value", "'f'"]),
    ("time,pos,f\n0,0,1\n1,1\n", ["line 3", "no value", "'f'"]),
    ("time,pos,f\n0,0,1\n1,inf,1\n", ["line 3", "infinite"]),
    ("time,pos,f\n0,0,1\n2,1,1\n2,2,1\n", ["line 4", "strictly increasing"]),
    ("time,pos,f\n0,0,1\n2,1,1\n1,2,1\n", ["line 4", "strictly increasing"]),
    ("time,pos,f\n0,0,1\n", ["at least 2"]),
    ("# only a comment\n", ["no header"]),
])
def test_read_errors_one_line_naming_line_and_column(tmp_path, body, words):
    p = _write(tmp_path / "r.csv", body)
    with pytest.raises(RecordingError) as e:
        read_recording(p, SPEC)
    msg = str(e.value)
    assert "\n" not in msg and msg.startswith("r.csv")
    for w in words:
        assert w in msg, msg


def test_read_a_motion_table_without_force(tmp_path):
    """The spec of a scene's [motion] table_columns: t and depth only, named in messages."""
    p = _write(tmp_path / "m.csv", "time,pos\n0,0\n1,2\n")
    rec = read_recording(p, "t=time,depth=pos*1e-3", required=("t", "depth"),
                         name="motion.table_columns")
    assert rec.force is None and list(rec.depth) == [0.0, 2e-3]
    with pytest.raises(SpecError, match=r"^motion.table_columns .*missing key 'depth'"):
        read_recording(p, "t=time", required=("t", "depth"), name="motion.table_columns")
    with pytest.raises(RecordingError, match=r"column 'z' \(for 'depth' in motion.table_columns\)"):
        read_recording(p, "t=time,depth=z", required=("t", "depth"), name="motion.table_columns")


def test_read_missing_file(tmp_path):
    with pytest.raises(RecordingError, match="not found"):
        read_recording(tmp_path / "nope.csv", SPEC)


def test_read_bad_spec_before_the_file(tmp_path):
    with pytest.raises(SpecError, match="unknown key 'z'"):
        read_recording(tmp_path / "nope.csv", "t=a,depth=b,force=c,z=d")


# -- tare -------------------------------------------------------------------------------------
def _in_air_then_contact(rng, offset, noise, n_air=400, n=1500):
    """~100 Hz irregular samples; zero force for n_air samples, then a ramp, plus offset + noise."""
    t = np.cumsum(0.01 * (1 + 0.3 * rng.uniform(-1, 1, n)))
    disp = 2e-3 * t
    f = np.zeros(n)
    f[n_air:] = 0.8 * (t[n_air:] - t[n_air])  # 0.8 N/s from the contact sample on
    return t, disp, f + offset + noise * rng.standard_normal(n), t[n_air]


@pytest.mark.parametrize("offset", [0.37, -1.2])
def test_tare_recovers_a_known_offset(offset):
    rng = np.random.default_rng(3)
    noise = 0.02
    t, d, f, t_contact = _in_air_then_contact(rng, offset, noise)
    ta = tare(t, f)
    assert ta.method == "force"
    # the mean of ~400 samples: its standard error is 0.02/20 = 1e-3 N
    assert abs(ta.offset - offset) < 4e-3, ta
    assert abs(ta.noise - noise) < 0.25 * noise
    # contact found within 0.2 s of the truth (the ramp reaches 5 noise levels in 0.125 s)
    assert -0.05 < ta.t_contact - t_contact < 0.2, (ta.t_contact, t_contact)
    assert ta.n_samples == ta.contact_index and f"{ta.offset:.6g}" in ta.message
    # a spike in air is not contact
    f2 = f.copy()
    f2[100] += 1.0
    assert abs(tare(t, f2).t_contact - ta.t_contact) < 1e-12


def test_tare_from_the_surface_depth():
    rng = np.random.default_rng(4)
    t, d, f, t_contact = _in_air_then_contact(rng, 0.5, 0.02)
    depth0 = -(d[400] - d[0])  # the tip reaches the surface at sample 400
    ta = tare(t, f, d, depth0=depth0)
    assert ta.method == "depth" and ta.contact_index == 400
    np.testing.assert_allclose(ta.offset, np.mean(f[:400]), rtol=0, atol=1e-15)


def test_tare_without_samples_in_air_is_stated():
    t = np.linspace(0, 1, 200)
    f = 3.0 * t + 0.1
    ta = tare(t, f)
    assert ta.offset == 0.0 and ta.method == "none" and "not tared" in ta.message


# -- motion table -------------------------------------------------------------------------------
def test_motion_table_from_the_first_row_and_simplified(tmp_path):
    t = np.linspace(10.0, 20.0, 1001)  # the recording's clock starts at 10 s
    corners_t = [10, 11, 16, 17, 20]
    corners_d = [0.03, 0.03, 0.04, 0.04, 0.035]
    d = np.interp(t, corners_t, corners_d)
    lines = "\n".join(f"{a!r},{b!r},0" for a, b in zip(t, d))
    p = _write(tmp_path / "m.csv", "t,d,f\n" + lines + "\n")
    rec = read_recording(p, "t=t,depth=d,force=f")
    times, disp = motion_samples(rec)
    np.testing.assert_allclose(times, t - 10.0, atol=1e-12)
    np.testing.assert_allclose(disp, d - 0.03, atol=1e-15)
    st, sd = motion_samples(rec, tolerance=1e-7)
    np.testing.assert_allclose(st, np.array(corners_t) - 10.0, atol=1e-9)
    np.testing.assert_allclose(sd, np.array(corners_d) - 0.03, atol=1e-12)
    # the simplified path stays within the tolerance of every row
    assert np.max(np.abs(np.interp(times, st, sd) - disp)) <= 1e-7


def _stage(rng, n=2500):
    """Irregular ~100 Hz times (30 % jitter) and a stage's path: rest, in at 2 mm/s, hold,
    out at 1 mm/s (corners at 1, 11, 14 s)."""
    t = np.cumsum(np.concatenate([[0.0], (1.0 + 0.3 * rng.uniform(-1, 1, n - 1)) / 100.0]))
    return t, np.interp(t, [0.0, 1.0, 11.0, 14.0, 25.0], [0.0, 0.0, 0.02, 0.02, 0.009])


@pytest.mark.parametrize("sigma", [1e-6, 3e-6, 1e-5])
def test_displacement_noise_and_the_denoised_path(sigma):
    rng = np.random.default_rng(4)
    t, d = _stage(rng)
    assert displacement_noise(t, d) < 1e-12  # irregular times alone are no noise
    measured = d + sigma * rng.standard_normal(t.size)
    noise = displacement_noise(t, measured)
    assert abs(noise / sigma - 1) < 0.1, noise
    path, rows = denoised_displacement(t, measured, MOTION_NOISE_FACTOR * noise)
    assert np.max(np.abs(path - measured)) <= MOTION_NOISE_FACTOR * noise + 1e-15
    assert rows < 20  # the 5 corners and a few more, not the noise
    # the velocity that drives the simulation: the stage's, away from the corners
    v = np.diff(path) / np.diff(t)
    mid = ((t[1:] > 2) & (t[1:] < 10)) | ((t[1:] > 15) & (t[1:] < 24))
    v_true = np.where(t[1:] < 11, 2e-3, -1e-3)[mid]
    assert np.max(np.abs(v[mid] - v_true)) < 0.02 * 1e-3 * (sigma / 1e-6), np.max(np.abs(v[mid] - v_true))
    raw = np.diff(measured) / np.diff(t)  # for scale: the measured rows' own velocity noise
    assert np.std(raw[mid] - v_true) > 50 * np.std(v[mid] - v_true)
    assert denoised_displacement(t, measured, 0.0)[1] == t.size
