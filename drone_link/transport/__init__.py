"""zenoh sessions, QoS, mutual TLS and access control, and counting what security refused."""
