"""``python -m adjointdoc``: the same command as the ``adjointdoc`` console script."""

import sys

from adjointdoc.cli.entry import main

sys.exit(main())
