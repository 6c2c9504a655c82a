"""python -m mission == t3-mission."""
import sys

from mission.cli import main

sys.exit(main())
