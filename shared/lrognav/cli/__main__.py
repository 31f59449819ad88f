import sys

from lrognav.cli import main

sys.exit(main())
