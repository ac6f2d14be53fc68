import sys

from trackenv.cli import main

sys.exit(main())
