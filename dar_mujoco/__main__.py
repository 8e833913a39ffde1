"""`python -m dar_mujoco` is the `dar` command."""

import sys

from .tools.cli import main

sys.exit(main())
