"""``python -m t3link``: the same as the ``t3link`` command."""
import sys

from t3link.cli import main

sys.exit(main())
