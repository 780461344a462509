"""``python -m friction_control``: see :mod:`friction_control.cli`."""
import sys

from friction_control.cli import main

sys.exit(main())
