"""Error types shared by the runtime, the tools and the trainer."""


class GraphsimInputError(ValueError):
    """Bad input data: the message names the file, record, track or field at fault."""


class MissingExtraError(ImportError):
    """An optional dependency is missing; the message names the extra that provides it."""


def install_hint(extra: str) -> str:
    """How to install the ``graphsim`` extra ``extra``."""
    return f"install it with: pip install 'graphsim[{extra}]'"


def require_extra(module: str, extra: str) -> None:
    """Raise :class:`MissingExtraError` unless ``module`` can be imported.

    Args:
        module: Top-level import name, e.g. ``"torch"``.
        extra: The ``graphsim`` extra that installs it, e.g. ``"train"``.
    """
    import importlib.util

    try:
        found = importlib.util.find_spec(module) is not None
    except (ImportError, ValueError):
        found = False
    if not found:
        raise MissingExtraError(f"'{module}' is not installed; {install_hint(extra)}")
