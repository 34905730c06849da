"""``python -m studies.validate``."""

import sys

from hybridlap.studies.validate.app import main

if __name__ == "__main__":
    sys.exit(main())
