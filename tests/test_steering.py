"""Duty-cycled spinning of a bevel-tipped beam in the tissue (needle.model = 'beam',
motion.duty_cycle): spun all the time, the bevel's lateral push averages out over each turn
and the path goes straight (docs/design.md, "Flexible needle")."""
import numpy as np
import pytest

from flexible import insertion, run

#: The runs' depth (10 mm on the crossed block: 550 steps each) and the turn's period, s
#: (2 mm of insertion a turn at 10 mm/s: 100 steps of 2 ms, sampled once a turn).
DEPTH, PERIOD = 10e-3, 0.2


@pytest.mark.slow
def test_spinning_all_the_time_goes_straight():
    """A 20° bevel spun a full turn every 2 mm (duty cycle 1) against the same bevel unspun:
    sampled once a turn, the spun tip stays within 0.2 of the unspun one's final deflection
    of the straight line (measured 39.2 µm against 479 µm); unspun, the bevel deflects it
    towards +x by more than 10 µm."""
    still = run(insertion(DEPTH), every=100)
    spun = run(insertion(DEPTH, duty=1.0, period=PERIOD), every=100)
    d0 = still["deflection"][-1]
    assert d0 > 1e-5
    assert np.abs(spun["deflection"]).max() <= 0.2 * d0, (spun["deflection"], d0)
    assert spun["depth"][-1] == pytest.approx(DEPTH, abs=1e-12)
