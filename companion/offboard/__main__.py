"""``python -m companion.offboard`` = ``adrc-sitl companion``."""
import sys

from companion.offboard.cli import main

if __name__ == "__main__":
    sys.exit(main())
