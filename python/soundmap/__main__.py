import sys

from soundmap.cli import main

sys.exit(main())
