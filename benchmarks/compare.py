"""MODQN-DV, MODQN, MORL-Baselines' Envelope and GPI-LS on one budget: one table, one figure."""

import sys

from modqn.apps.compare import main

if __name__ == "__main__":
    sys.exit(main())
