import sys

from eps_rt.cli import main

sys.exit(main())
