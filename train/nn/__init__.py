"""Torch layers: the spatio-temporal graph convolution, attention, input normalisation."""
