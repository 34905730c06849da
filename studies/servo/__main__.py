"""``python -m studies.servo``."""

import sys

from hybridlap.studies.servo.app import main

if __name__ == "__main__":
    sys.exit(main())
