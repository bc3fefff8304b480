"""SUMO-based simulated pedestrian-crossing benchmark (extra ``sim``)."""
