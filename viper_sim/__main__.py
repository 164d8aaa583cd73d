import sys

from viper_sim.cli import main

sys.exit(main())
