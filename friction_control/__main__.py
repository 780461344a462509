"""``python -m friction_control``: see :mod:`friction_control.commands.cli`."""
import sys

from friction_control.commands.cli import main

sys.exit(main())
