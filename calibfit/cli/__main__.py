"""``python -m calibfit.cli``: the command line."""

import sys

from calibfit.cli import main

sys.exit(main())
