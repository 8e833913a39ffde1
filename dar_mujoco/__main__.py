"""`python -m dar_mujoco` is the `dar` command."""

import sys

from .cli import main

sys.exit(main())
