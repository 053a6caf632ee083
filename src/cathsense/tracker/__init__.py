"""EM tracker sensor poses and time alignment."""
