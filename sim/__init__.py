"""The embedded simulated arena: scene generators (generators), renderers for both cameras (raycast, render),
simulated motion capture (mocap), the simulated sensor source (world), the quadrotor plant (vehicle) and the
paper's scenarios (scenario). It stands in for the real arena behind ``world``'s interfaces; see docs/world.md."""
