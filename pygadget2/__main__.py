"""`python -m pygadget2 [--options FILE] PARAMFILE [RESTARTFLAG]` (see pygadget2.main)."""

import sys

from .main import main

sys.exit(main())
