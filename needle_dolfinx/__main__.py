"""``python -m needle_dolfinx``: the ``needle-dolfinx`` command (:mod:`needle_dolfinx.cli`)."""
import sys

from needle_dolfinx.cli import main

__all__ = ["main"]

if __name__ == "__main__":
    sys.exit(main())
