import sys

from multicup.cli import main

sys.exit(main())
