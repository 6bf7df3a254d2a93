"""What the onboard node flies: the vehicle boundary (:mod:`.base`) and its adapters."""
