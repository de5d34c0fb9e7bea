"""``python -m topobench.cli``: the ``bench`` command."""

import sys

from topobench.cli import main

sys.exit(main())
