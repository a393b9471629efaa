"""``python -m consensus_mj`` is the ``consensus-mj`` command."""

import sys

from .cli import main

sys.exit(main())
