"""`python -m cli …` is the `ibr` command (how `ibr serve` starts its embedded `ibr worker`)."""

import sys

from cli.main import main

sys.exit(main())
