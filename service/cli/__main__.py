"""``python -m terrashade.service.cli``."""

from terrashade.service.cli import main

raise SystemExit(main())
