"""`python -m hybridnav` (and `torchrun -m hybridnav`) runs the command line."""

import sys

from hybridnav.cli import main

sys.exit(main())
