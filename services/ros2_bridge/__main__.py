import sys

from services.ros2_bridge.service import main

sys.exit(main())
