"""zenoh link between the ground and the onboard node (see docs/link.md).

- ``drone_link.ground``: ``DroneClient`` (send a leg, stream references, state/events, commands, ``fly_path``).
- ``drone_link.simulated.drones``: ``start_sim_drone`` (onboard node + simulated vehicle on loopback, and a client).
- ``drone_link.onboard``: the onboard node (``agentic-diffusion onboard``): NMPC loop, watchdog, geofence.
- ``drone_link.vehicles.base``: the vehicle-adapter interface and the simulator's adapter.
- ``drone_link.wire.messages`` / ``keys`` / ``session``: wire format, key expressions, zenoh configuration and QoS.
"""
