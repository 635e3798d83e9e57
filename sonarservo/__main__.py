"""``python -m sonarservo``: the same as the ``sonarservo`` command."""
from sonarservo.cli import main

raise SystemExit(main())
