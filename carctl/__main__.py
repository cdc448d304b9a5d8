"""Allow ``python -m carctl``."""

from carctl.cli import main

raise SystemExit(main())
