"""The command line's messages (needle_dolfinx.logs): one line each on stderr."""
from __future__ import annotations

import logging
import warnings

from needle_dolfinx import logs


def test_a_python_warning_is_one_line(capsys):
    loggers = [logging.getLogger(logs.LOGGER_NAME), logging.getLogger("py.warnings")]
    kept = [(lg.handlers[:], lg.propagate, lg.level) for lg in loggers]
    logs.setup(jit=False)
    logging.captureWarnings(False)  # pytest's own capture may have replaced logging's: anew,
    logging.captureWarnings(True)  # as FFCx switches it on
    try:  # what warnings.warn calls once its filters let a warning through (pytest records those)
        warnings.showwarning(RuntimeWarning("overflow encountered in matmul"), RuntimeWarning, "kernel.py", 318,
                             line="    return float(np.sqrt(x @ x))")
    finally:
        logging.captureWarnings(False)
        for lg, (handlers, propagate, level) in zip(loggers, kept):
            lg.handlers[:], lg.propagate = handlers, propagate
            lg.setLevel(level)
    err = capsys.readouterr().err
    assert err.splitlines() == ["needle-dolfinx: warning: kernel.py:318: RuntimeWarning: overflow encountered "
                                "in matmul"], err
