"""``python -m motionlearn``: the science's local commands (run, protocols, schema)."""

import sys

from motionlearn.cli import main

sys.exit(main())
