"""``python -m marlspec`` runs the CLI."""

from __future__ import annotations

import sys

from marlspec.cli import main

sys.exit(main())
