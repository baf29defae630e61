"""`python -m uavfl`: the same entry point as the `uavfl` command."""

from uavfl.cli import main

raise SystemExit(main())
