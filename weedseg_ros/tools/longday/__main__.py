"""``python -m weedseg_ros.tools.longday CHECK ...``: see :mod:`weedseg_ros.tools.longday`."""

import sys

from weedseg_ros.tools.longday import main

sys.exit(main())
