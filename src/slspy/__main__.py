"""``python -m slspy``: the same command line as the ``slspy`` script (:mod:`slspy.cli`)."""

import sys

from slspy.cli import main

if __name__ == "__main__":
    sys.exit(main())
