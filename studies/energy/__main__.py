"""``python -m studies.energy``."""

import sys

from hybridlap.studies.energy.app import main

if __name__ == "__main__":
    sys.exit(main())
