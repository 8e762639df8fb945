import sys

from terragp.cli import main

sys.exit(main())
