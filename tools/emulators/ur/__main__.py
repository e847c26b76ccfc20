"""`python -m tools.emulators.ur --host 127.0.0.1`: serves until Ctrl-C."""

from tools.emulators.ur.process import main

main()
