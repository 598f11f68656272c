"""Recordings at their edges: a force that falls on contact, a stage path with one sample
between its corners.

- A load cell mounted the other way reads the contact as a fall: the tare's offset and
  contact time are those of the same recording read the right way round (the force
  mirrored about its plateau), and the contact within two samples of where the ramp
  starts (placed here), the offset within 4 noise levels / sqrt(n) of the plateau.
- The denoised stage path passes within its tolerance of every sample, corners with a
  single sample between them included (a corner missed there is a 0.5 mm path error
  against a 1 µm tolerance); the corners of the motion are rows of the path.
"""
from __future__ import annotations

import numpy as np
import pytest

from needle_dolfinx.inputs.recording import denoised_displacement, displacement_noise, tare


def _ramp(sign: float, seed: int = 3):
    """A plateau at 0.2 N with 2 mN of noise, then from sample 140 a ramp of 6 mN a
    sample, rising (sign +1) or falling (-1), at irregular ~100 Hz times."""
    rng = np.random.default_rng(seed)
    n, start = 400, 140
    t = np.cumsum(rng.uniform(0.008, 0.012, n))
    noise = 2e-3 * rng.standard_normal(n)
    ramp = 6e-3 * np.clip(np.arange(n) - start, 0, None)
    return t, 0.2 + noise + sign * ramp, start, 0.2


@pytest.mark.parametrize("seed", [3, 4, 5])
def test_tare_of_a_force_that_falls_on_contact(seed):
    t, up, start, base = _ramp(+1.0, seed)
    _, down, _, _ = _ramp(-1.0, seed)
    a, b = tare(t, up), tare(t, down)
    assert b.method == "force" and b.n_samples > 100
    # the same contact and the same offset as the sensor mounted the right way round
    assert b.contact_index == a.contact_index and b.n_samples == a.n_samples
    assert b.offset == pytest.approx(a.offset, rel=1e-12) and b.t_contact == a.t_contact
    # and both right: the ramp starts at `start`
    assert abs(b.contact_index - start) <= 2, (b.contact_index, start)
    assert abs(b.offset - base) < 4 * 2e-3 / np.sqrt(b.n_samples)
    # mirrored about the plateau, the falling force is the rising one
    mirrored = tare(t, 2 * base - down)
    assert mirrored.contact_index == b.contact_index


@pytest.mark.parametrize("d", [[0, 0, 1e-3, 1e-3, 1e-3, 1e-3, 1e-3],  # a 1 mm move between two samples
                               [0, 0, 1e-3, 1e-3, 0, 0],  # in and out
                               [0, 0, 0, 0.5e-3, 1e-3, 1e-3, 1e-3, 0.5e-3, 0, 0]])
def test_denoised_path_keeps_a_corner_with_one_sample_between(d):
    """Stage paths whose corners have one sample between them: the Douglas-Peucker
    recursion then reaches segments with a single interior sample, a corner."""
    d = np.array(d, float)
    t = np.arange(d.size) * 0.01
    tol = 1e-6
    path, rows = denoised_displacement(t, d, tol)
    assert np.abs(path - d).max() <= tol, np.abs(path - d).max()
    # every corner of the motion (a change of slope) is a row of the path
    slope = np.diff(d) / np.diff(t)
    corners = 1 + np.flatnonzero(np.abs(np.diff(slope)) > 1e-9)
    np.testing.assert_array_equal(path[corners], d[corners])
    assert rows == len(corners) + 2


@pytest.mark.parametrize("seed", [1, 2])
def test_denoised_noisy_path_stays_within_tolerance_of_every_sample(seed):
    rng = np.random.default_rng(seed)
    t = np.sort(rng.uniform(0, 2.0, 300))
    clean = np.interp(t, [0, 0.5, 0.52, 1.2, 1.21, 2.0], [0, 1e-3, 1e-3, -0.3e-3, -0.3e-3, 0.2e-3])
    d = clean + 1e-6 * rng.standard_normal(t.size)
    tol = 5e-6
    path, rows = denoised_displacement(t, d, tol)
    assert np.abs(path - d).max() <= tol and rows < 40


@pytest.mark.parametrize("seed", [6, 7])
def test_displacement_noise_on_irregular_times(seed):
    """The noise level of a stage path sampled at irregular times (spacings 2-18 ms) with
    σ = 2 µm on a fast ramp: within 12 % of σ (300 samples; the line through a sample's
    neighbours at their own times, so the ramp itself leaves nothing)."""
    rng = np.random.default_rng(seed)
    t = np.cumsum(rng.uniform(0.002, 0.018, 300))
    clean = np.interp(t, [t[0], 1.0, 2.0, t[-1]], [0.0, 20e-3, 20e-3, 5e-3])  # 20 mm/s, hold, out
    sigma = 2e-6
    est = displacement_noise(t, clean + sigma * rng.standard_normal(t.size))
    assert est == pytest.approx(sigma, rel=0.12), est
    assert displacement_noise(t, clean) < 1e-3 * sigma  # no noise: the corners alone
