import sys

from services.perception.service import main

sys.exit(main())
