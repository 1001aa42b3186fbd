"""``python -m highwayllm``: the same as the ``highwayllm`` command."""

from highwayllm.cli import main

raise SystemExit(main())
