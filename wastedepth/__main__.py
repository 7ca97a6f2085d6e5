import sys

from wastedepth.cli import main

sys.exit(main())
