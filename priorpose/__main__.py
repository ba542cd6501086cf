import sys

from priorpose.cli import main

sys.exit(main())
