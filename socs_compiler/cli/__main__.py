"""``python -m socs_compiler.cli``: the ``socs`` command."""

import sys

from . import main

sys.exit(main())
