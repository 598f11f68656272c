"""A figure's title fits its width: a fit's title names every key with its value (seven keys:
~200 characters), which on one line runs off both edges of fit.png."""
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import pytest  # noqa: E402

from needle_dolfinx.plotting import fit_width  # noqa: E402

#: The title of the 7-key phantom fit, as calibration/fit_files.py writes it.
TITLE = ("fit (converged): tissue.E = 9.643e+04, tissue.E1 = 6.345e+04, tissue.tau = 1.046, "
         "friction.K = 50.12, puncture.force = 0.9891, cutting.force = 0.09657, "
         "needle.depth0 = -0.001982; RMSE 0.0227 N, NRMSE 0.0196, R² 0.9978")


@pytest.mark.parametrize("width", [5.0, 11.0, 13.0])
def test_a_long_title_is_drawn_within_the_figure(width):
    """Drawn by matplotlib's renderer, the suptitle's box lies inside the figure's, and no word
    is lost or split."""
    fig = plt.figure(figsize=(width, 4.0))
    text = fig.suptitle(fit_width(fig, TITLE), fontsize=10)
    fig.canvas.draw()
    box, page = text.get_window_extent(), fig.bbox
    plt.close(fig)
    assert box.x0 >= page.x0 and box.x1 <= page.x1, (box, page)
    assert text.get_text().split() == TITLE.split()


def test_a_short_title_stays_on_one_line():
    fig = plt.figure(figsize=(11.0, 4.0))
    assert fit_width(fig, "fit (converged): tissue.E = 1e4") == "fit (converged): tissue.E = 1e4"
    plt.close(fig)
