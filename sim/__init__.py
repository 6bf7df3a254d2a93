"""The embedded simulated world: scenes and their generators (catalogue, generators), the two cameras
(camera) and their renderers (raycast, render), occupancy and A*, motion capture (mocap), the sensor interface
(world) and the quadrotor plant (vehicle). See docs/world.md."""
