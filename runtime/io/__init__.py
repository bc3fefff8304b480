"""Bytes in and out: mcap logs, the zenoh key layout, Foxglove scene output. No model math."""
