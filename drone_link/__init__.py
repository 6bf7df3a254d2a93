"""The zenoh link between the ground and the onboard node (docs/link.md), in rooms:

- ``drone_link.wire``: what crosses the link: key expressions, typed binary messages and their codes, and
  ``receive`` (decode, check, count), the one way both sides take a message in.
- ``drone_link.transport``: zenoh sessions and QoS, mutual TLS and access control, counting what security refused,
  the other side's liveliness.
- ``drone_link.drone``: the ``Drone`` protocol the tools and the server fly through, with its value types.
- ``drone_link.ground``: ``DroneClient`` (transport and reference stream) and ``LegFlight`` (one leg's state
  machine over the client's public API).
- ``drone_link.onboard``: ``FlightExecutive`` (modes, legs, control; no transport), ``OnboardNode`` (the executive
  on the link), the watchdog, the geofence, and ``agentic-diffusion onboard`` for real vehicles.
- ``drone_link.vehicles``: the vehicle boundary (``VehicleAdapter`` and its capability protocols) and the adapters.
- ``drone_link.simulated``: the simulated drones, the one room that imports ``sim`` (the import contract).
- ``drone_link.lease``: ``DroneLease``, who may move one drone right now.
"""
