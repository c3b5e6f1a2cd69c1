import sys

from simworld.process import main

sys.exit(main())
