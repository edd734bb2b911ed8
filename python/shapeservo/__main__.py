"""``python -m shapeservo``."""

from shapeservo.cli import console

console()
