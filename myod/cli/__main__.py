"""``python -m myod.cli``: the same as the ``myod`` command."""

import sys

from myod.cli import main

sys.exit(main())
