import sys

from bench_sim.cli import main

sys.exit(main())
