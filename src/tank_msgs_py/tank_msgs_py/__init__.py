"""Topic contract of the tank line: names, types, QoS, units, packing and validation."""
