import sys

from services.room_clip.service import main

sys.exit(main())
