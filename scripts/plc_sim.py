#!/usr/bin/env python3
"""The PLC simulator without ROS: an OPC UA server running the tank line (docs/plant_io.md).

    scripts/plc_sim.py --port 4840 --pki out/plc_pki --users plc_users.yaml --speed 60
    scripts/plc_sim.py --hash-password < password.txt     # a hash for the users file

The same as ``ros2 run tank_plant plc_sim``; tank_plant.plc_server has the options.
"""
import sys

from tank_plant.plc_server import main

if __name__ == '__main__':
    sys.exit(main())
