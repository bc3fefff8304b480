"""What an annotated log was made from, recorded inside it, so a rerun can skip it safely.

``graphsim annotate`` writes one mcap ``Metadata`` record named ``graphsim.annotate`` as the
last record of the data section, just before the log is finished and renamed into place: the
input's SHA-256, the model file's SHA-256 and id, the map file's SHA-256 when the map is not inside
the input (a ROS 2 bag's Lanelet2 ``.osm``: recorded by content, so a moved map is the same map and
an edited one at the same path is not), the graphsim version and a digest of the options that
change the output bytes. A rerun skips a log only when its output opens as a
finished mcap (footer and summary intact), carries this record, and every field equals what the
rerun would write; anything else (no output, a foreign or damaged file, another input, model,
version or option) is redone. No time or host goes in, so a rerun's output is byte-identical.
"""

from __future__ import annotations

import functools
import hashlib
import json
from dataclasses import dataclass, fields
from pathlib import Path
from typing import IO

from mcap.reader import make_reader

from graphsim.runtime import __version__

RECORD_NAME = "graphsim.annotate"
_READ_BYTES = 1 << 20


@dataclass(frozen=True)
class Provenance:
    """The inputs of one annotated log (all strings: an mcap metadata record maps str to str).

    Attributes:
        input_sha256: Hex SHA-256 of the input file's bytes.
        model_sha256: Hex SHA-256 of the ONNX file.
        model_id: The model's ``ModelMetadata.model_id``.
        map_sha256: Hex SHA-256 of the map file's bytes (a ROS 2 bag's Lanelet2 ``.osm``); empty
            for a graphsim log, whose map is a record of the input (in ``input_sha256``).
        graphsim_version: The ``graphsim`` version that wrote the log.
        options_sha256: Hex SHA-256 of the output-changing options (:func:`options_digest`).
    """

    input_sha256: str
    model_sha256: str
    model_id: str
    map_sha256: str
    graphsim_version: str
    options_sha256: str

    def __post_init__(self) -> None:
        for name in ("input_sha256", "model_sha256", "map_sha256", "options_sha256"):
            value = getattr(self, name)
            if name == "map_sha256" and value == "":
                continue
            if len(value) != 64 or any(c not in "0123456789abcdef" for c in value):
                raise ValueError(f"provenance field '{name}' is not a hex SHA-256: {value!r}")

    def to_metadata(self) -> dict[str, str]:
        """The record's key/value map."""
        return {f.name: getattr(self, f.name) for f in fields(self)}

    @classmethod
    def from_metadata(cls, metadata: dict[str, str]) -> Provenance | None:
        """Inverse of :meth:`to_metadata`; ``None`` when a field is missing, extra or malformed."""
        names = {f.name for f in fields(cls)}
        if set(metadata) != names:
            return None
        try:
            return cls(**{k: str(v) for k, v in metadata.items()})
        except ValueError:
            return None


class HashingReader:
    """A read-only binary file that hashes every byte read through it (SHA-256)."""

    def __init__(self, f: IO[bytes]) -> None:
        self._f = f
        self._hash = hashlib.sha256()

    def read(self, size: int = -1) -> bytes:
        data = self._f.read(size)
        self._hash.update(data)
        return data

    def tell(self) -> int:
        return self._f.tell()

    def hexdigest_to_end(self) -> str:
        """Read (and hash) whatever the consumer left unread, then the file's SHA-256."""
        while chunk := self.read(_READ_BYTES):
            del chunk
        return self._hash.hexdigest()


def file_sha256(path: Path) -> str:
    """Hex SHA-256 of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while chunk := f.read(_READ_BYTES):
            h.update(chunk)
    return h.hexdigest()


@functools.lru_cache(maxsize=16)
def _file_sha256_cached(path: str, size: int, mtime_ns: int) -> str:
    return file_sha256(Path(path))


def cached_file_sha256(path: Path) -> str:
    """Hex SHA-256 of a file every log of a run shares (the model, a map), cached per (path, size,
    mtime): one hash per process."""
    st = path.stat()
    return _file_sha256_cached(str(path.resolve()), st.st_size, st.st_mtime_ns)


def options_digest(settings: dict[str, object]) -> str:
    """Hex SHA-256 of JSON-ready settings (keys sorted), the output-changing options of a run."""
    return hashlib.sha256(json.dumps(settings, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


def make_provenance(
    input_sha256: str, model_path: Path, model_id: str, settings: dict[str, object], map_path: Path | None = None
) -> Provenance:
    """The record a run with this input, model, map file (``None``: the map is in the input) and
    settings writes."""
    return Provenance(
        input_sha256=input_sha256,
        model_sha256=cached_file_sha256(model_path),
        model_id=model_id,
        map_sha256="" if map_path is None else cached_file_sha256(map_path),
        graphsim_version=__version__,
        options_sha256=options_digest(settings),
    )


def read_provenance(path: Path) -> Provenance | None:
    """The record of a finished annotated log; ``None`` when the file is missing, is not a
    finished mcap (no footer / summary) or carries no valid record."""
    try:
        with open(path, "rb") as f:
            reader = make_reader(f)
            if reader.get_summary() is None:
                return None
            found = [dict(m.metadata) for m in reader.iter_metadata() if m.name == RECORD_NAME]
    except Exception:  # any reader failure means "not a finished annotated log": redo it
        return None
    return Provenance.from_metadata(found[-1]) if len(found) == 1 else None


def stale_reason(
    output: Path,
    input_path: Path,
    model_path: Path,
    model_id: str,
    settings: dict[str, object],
    map_path: Path | None = None,
) -> str | None:
    """Why ``output`` must be (re)made from ``input_path`` (and ``map_path``, a map file outside
    the input), or ``None`` when it is finished and its record equals what this run would write
    (the input is hashed only when all else matches)."""
    if not output.is_file():
        return "no output"
    found = read_provenance(output)
    if found is None:
        return "output is not a finished annotated log"
    wanted = {
        "model": (found.model_sha256, cached_file_sha256(model_path)),
        "model id": (found.model_id, model_id),
        "map": (found.map_sha256, "" if map_path is None else cached_file_sha256(map_path)),
        "graphsim version": (found.graphsim_version, __version__),
        "options": (found.options_sha256, options_digest(settings)),
    }
    for what, (have, want) in wanted.items():
        if have != want:
            return f"output was made with another {what}"
    if found.input_sha256 != file_sha256(input_path):
        return "output was made from another input"
    return None
