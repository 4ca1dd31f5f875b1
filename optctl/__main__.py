import sys

from optctl.app.cli import main

sys.exit(main())
