import sys

from sim.crazyflie.cli import main

sys.exit(main(sys.argv[1:]))
