import sys

from services.kobuki.service import main

sys.exit(main())
