"""The applications and their command lines: annotate, stream, replay, and the ``graphsim`` dispatcher."""
