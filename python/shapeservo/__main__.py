"""``python -m shapeservo``."""

import sys

from shapeservo.cli import main

sys.exit(main())
