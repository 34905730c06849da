"""``python -m studies.gear_opt``: the gear study's command line."""

import sys

from hybridlap.studies.gear_opt.app import main

if __name__ == "__main__":
    sys.exit(main())
