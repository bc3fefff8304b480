"""Converters from real driving datasets (nuScenes, Argoverse 2) to graphsim logs."""
