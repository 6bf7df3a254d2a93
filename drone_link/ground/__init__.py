"""The ground side of the link: the zenoh client (:mod:`.client`) and the per-leg state machine (:mod:`.leg_flight`)."""
