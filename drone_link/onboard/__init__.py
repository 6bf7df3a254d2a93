"""The onboard side: the flight executive (modes, legs, control), the watchdog, the geofence, and the node that
puts them on the link."""
