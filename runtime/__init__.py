"""graphsim edge runtime: numpy preprocessing in front of onnxruntime, mcap and zenoh I/O.

Nothing under ``graphsim.runtime`` imports torch or scikit-learn.

Importing this package turns onnxruntime's telemetry off for the process: onnxruntime reads
``ORT_DISABLE_TELEMETRY`` once, when it is imported, and otherwise writes a device id and an
event database under ``~/.cache/Microsoft/DeveloperTools/.onnxruntime/`` and resolves its
collector's host name, which an edge runtime inside a vehicle must not do. Every graphsim
module that loads onnxruntime imports this package first (``graphsim.train``,
``graphsim.export`` and ``graphsim.tools`` import it from their ``__init__``); a program that
embeds the runtime must import graphsim before onnxruntime, or set the variable itself. An
explicit value in the environment is kept.
"""

import os

os.environ.setdefault("ORT_DISABLE_TELEMETRY", "1")

__version__ = "0.1.0"

# Bumped whenever preprocessing output changes for the same input and config; a model
# exported with another version is refused by the runtime. 2: speeds within 1e-6 m/s below a
# moving threshold count as moving (preprocessing/motion.py).
PREPROCESS_VERSION = 2
