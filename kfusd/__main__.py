import sys

from kfusd.cli import main

sys.exit(main())
