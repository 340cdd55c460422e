"""``python -m app.cli``: the same as the ``pushlab`` command."""

import sys

from app.cli import main

sys.exit(main())
