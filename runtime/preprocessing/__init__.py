"""The paper's preprocessing in numpy: frames and windows, clustering, relative importance, features, adjacency."""
