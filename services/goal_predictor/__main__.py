import sys

from services.goal_predictor.service import main

sys.exit(main())
