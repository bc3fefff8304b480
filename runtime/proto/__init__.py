"""Generated protobuf classes of the ``graphsim.v1`` wire format (see ``docs/format.md``).

Regenerate after editing ``graphsim.proto`` with::

    python -m grpc_tools.protoc -I runtime/proto --python_out=runtime/proto --pyi_out=runtime/proto \
        runtime/proto/graphsim.proto
"""

from graphsim.runtime.proto import graphsim_pb2 as pb

__all__ = ["pb"]
