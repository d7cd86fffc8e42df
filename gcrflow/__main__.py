"""``python -m gcrflow``: the same as the ``gcrflow`` command."""

from gcrflow.cli import main

raise SystemExit(main())
