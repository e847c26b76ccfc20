"""`python -m tools.adversarial.attacks`: the command line (tools/adversarial/attacks/cli.py)."""

import sys

from tools.adversarial.attacks.cli import main

sys.exit(main())
