"""Reading the JSON files of source datasets with errors that name the file."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from graphsim.runtime.common.errors import GraphsimInputError


def read_json(path: Path, what: str, missing: str) -> Any:
    """The parsed JSON of ``path``.

    Args:
        path: The file.
        what: What the file is, for the unreadable-file message ("map expansion").
        missing: The message for a file that does not exist ("map expansion file not found").

    Raises:
        GraphsimInputError: ``"{path}: {missing}"`` or ``"{path}: unreadable {what}: {reason}"``.
    """
    try:
        with open(path, encoding="utf-8") as f:
            return json.load(f)
    except FileNotFoundError:
        raise GraphsimInputError(f"{path}: {missing}") from None
    except (OSError, json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise GraphsimInputError(f"{path}: unreadable {what}: {exc}") from exc
