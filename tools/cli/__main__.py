"""`python -m tools.cli ...`: the same as the `hasten` console script."""

import sys

from tools.cli.main import main

sys.exit(main())
