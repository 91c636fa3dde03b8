"""``python -m semkp_rs.cli``: the ``semkp`` command."""

import sys

from semkp_rs.cli import main

sys.exit(main())
