"""The simulated drones: where the link meets the simulator (the only ``drone_link`` package that imports ``sim``)."""
