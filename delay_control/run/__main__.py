"""``python -m delay_control.run [run flags]`` / ``python -m delay_control.run sweep --table N``."""

from __future__ import annotations

from delay_control.run.cli import main

raise SystemExit(main())
