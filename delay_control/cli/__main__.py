"""``python -m delay_control.cli``: the ``delay-control`` command."""

import sys

from delay_control.cli import main

sys.exit(main())
