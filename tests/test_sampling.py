"""The sensor's reading of a curve: window means at the samples.

Expected values: dense quadrature of the linear interpolant, closed forms of a step and a
line, and the windows' definition (centred, half the larger neighbouring interval).
"""
import numpy as np
import pytest

from needle_dolfinx.calibration.sampling import sample_windows, window_means


def dense_mean(t, f, a, b, n=200_001):
    x = np.linspace(a, b, n)
    return np.trapz(np.interp(x, t, f), x) / (b - a)


def test_window_means_against_dense_quadrature_and_beyond_the_ends():
    rng = np.random.default_rng(1)
    t = np.sort(rng.uniform(0.0, 5.0, 120))
    f = np.cos(3 * t) + t
    a = rng.uniform(-0.5, 5.0, 40)
    b = a + rng.uniform(0.01, 0.6, 40)
    got = window_means(t, np.stack([f, 2 * f], axis=1), a, b)
    assert got.shape == (40, 2)
    for i in range(40):
        # held at the end values outside the curve's span
        tt = np.concatenate([[min(a[i], t[0]) - 1.0], t, [max(b[i], t[-1]) + 1.0]])
        ff = np.concatenate([[f[0]], f, [f[-1]]])
        ref = dense_mean(tt, ff, a[i], b[i])
        assert got[i, 0] == pytest.approx(ref, abs=1e-6)
        assert got[i, 1] == pytest.approx(2 * ref, abs=2e-6)
    # a window of no width reads the value there
    np.testing.assert_allclose(window_means(t, f, t[3:6], t[3:6]), f[3:6], rtol=0, atol=1e-15)


def test_sample_windows_are_centred_and_cover_irregular_times():
    t = np.array([0.0, 0.01, 0.023, 0.030, 0.045])
    a, b = sample_windows(t)
    np.testing.assert_allclose(b - t, t - a, rtol=0, atol=1e-15)
    np.testing.assert_allclose(b - a, [0.01, 0.013, 0.013, 0.015, 0.015], rtol=0, atol=1e-15)
    assert np.all(b[:-1] >= a[1:])  # no gap between neighbouring windows
    # a line (defined beyond the first and last windows) is read at the sample itself
    x = np.linspace(-0.1, 0.1, 7)
    np.testing.assert_allclose(window_means(x, 2.0 + 3.0 * x, a, b), 2.0 + 3.0 * t, rtol=0, atol=1e-14)


def test_a_drop_between_two_samples_moves_the_reading_continuously():
    # samples 10 ms apart, a drop of 1 N over 1 ms placed between two of them: read at
    # instants no sample sees it move; the window mean of the sample whose window holds
    # it follows its time, d(mean)/dt* = 1 N / the window's width
    t = np.arange(0.0, 0.2, 0.01)
    a, b = sample_windows(t)

    def curve(ts):
        x = np.linspace(0.0, 0.2, 4001)
        return x, np.where(x < ts, 1.0, 0.0) + np.where((x >= ts) & (x < ts + 1e-3), 1.0 - (x - ts) / 1e-3, 0.0)
    readings, points = [], []
    for ts in (0.0512, 0.0522, 0.0532):
        x, f = curve(ts)
        readings.append(window_means(x, f, a, b))
        points.append(np.interp(t, x, f))
    assert np.array_equal(points[0], points[1]) and np.array_equal(points[1], points[2])
    i = 5  # t = 0.05 s: its window [0.045, 0.055] holds the drop
    slope = (readings[2][i] - readings[0][i]) / 0.002
    assert slope == pytest.approx(1.0 / 0.01, rel=1e-3)
    assert readings[1][i] == pytest.approx((0.0522 + 0.0005 - 0.045) / 0.01, abs=1e-9)
    others = np.delete(np.arange(t.size), i)
    np.testing.assert_allclose(readings[0][others], readings[2][others], rtol=0, atol=1e-12)
