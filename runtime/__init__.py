"""graphsim edge runtime: numpy preprocessing in front of onnxruntime, mcap and zenoh I/O.

Nothing under ``graphsim.runtime`` imports torch or scikit-learn.
"""

__version__ = "0.1.0"

# Bumped whenever preprocessing output changes for the same input and config; a model
# exported with another version is refused by the runtime.
PREPROCESS_VERSION = 1
