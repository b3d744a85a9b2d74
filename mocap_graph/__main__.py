"""``python -m mocap_graph demo | hand | check FILE`` (see :mod:`mocap_graph.cli`)."""

import sys

from .cli import main

sys.exit(main())
