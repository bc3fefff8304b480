"""The labelled dataset folder shared by the simulator and the converters: manifest, splits, label rules."""
