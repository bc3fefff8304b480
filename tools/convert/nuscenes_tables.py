"""The 13 JSON tables of a nuScenes v1.0 release, read directly and validated.

Every token link the converter follows is checked once on load, so a broken link is an error
naming the file, the record and the field, never a ``KeyError`` half-way through a scene.
The official devkit is not used (it pins numpy < 2).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.tools.convert.jsonfile import read_json

Record = dict[str, Any]

# table -> fields every record must have (the v1.0 schema)
TABLE_FIELDS: dict[str, tuple[str, ...]] = {
    "attribute": ("token", "name", "description"),
    "calibrated_sensor": ("token", "sensor_token", "translation", "rotation", "camera_intrinsic"),
    "category": ("token", "name", "description"),
    "ego_pose": ("token", "timestamp", "rotation", "translation"),
    "instance": ("token", "category_token", "nbr_annotations", "first_annotation_token", "last_annotation_token"),
    "log": ("token", "logfile", "vehicle", "date_captured", "location"),
    "map": ("token", "log_tokens", "category", "filename"),
    "sample": ("token", "timestamp", "prev", "next", "scene_token"),
    "sample_annotation": (
        "token",
        "sample_token",
        "instance_token",
        "visibility_token",
        "attribute_tokens",
        "translation",
        "size",
        "rotation",
        "prev",
        "next",
        "num_lidar_pts",
        "num_radar_pts",
    ),
    "sample_data": (
        "token",
        "sample_token",
        "ego_pose_token",
        "calibrated_sensor_token",
        "timestamp",
        "fileformat",
        "is_key_frame",
        "height",
        "width",
        "filename",
        "prev",
        "next",
    ),
    "scene": ("token", "log_token", "nbr_samples", "first_sample_token", "last_sample_token", "name", "description"),
    "sensor": ("token", "channel", "modality"),
    "visibility": ("token", "level", "description"),
}

# (table, field) -> referenced table; "" is allowed only for prev/next links
LINKS: dict[tuple[str, str], str] = {
    ("calibrated_sensor", "sensor_token"): "sensor",
    ("instance", "category_token"): "category",
    ("instance", "first_annotation_token"): "sample_annotation",
    ("instance", "last_annotation_token"): "sample_annotation",
    ("sample", "scene_token"): "scene",
    ("sample", "prev"): "sample",
    ("sample", "next"): "sample",
    ("sample_annotation", "sample_token"): "sample",
    ("sample_annotation", "instance_token"): "instance",
    ("sample_annotation", "prev"): "sample_annotation",
    ("sample_annotation", "next"): "sample_annotation",
    ("sample_data", "sample_token"): "sample",
    ("sample_data", "ego_pose_token"): "ego_pose",
    ("sample_data", "calibrated_sensor_token"): "calibrated_sensor",
    ("sample_data", "prev"): "sample_data",
    ("sample_data", "next"): "sample_data",
    ("scene", "log_token"): "log",
    ("scene", "first_sample_token"): "sample",
    ("scene", "last_sample_token"): "sample",
}
OPTIONAL_LINKS = frozenset({"prev", "next"})


@dataclass(frozen=True)
class NuScenesTables:
    """All tables of one release, keyed by token.

    Attributes:
        root: The version folder (e.g. ``.../v1.0-mini``).
        tables: table name -> token -> record.
    """

    root: Path
    tables: dict[str, dict[str, Record]]

    def file(self, table: str) -> Path:
        """The JSON file of a table (for error messages)."""
        return self.root / f"{table}.json"

    def get(self, table: str, token: str, where: str) -> Record:
        """A record by token, or an error naming ``where`` (the referring file and record)."""
        record = self.tables[table].get(token)
        if record is None:
            raise GraphsimInputError(f"{where}: refers to missing {table} token '{token}' ({self.file(table)})")
        return record


def _read_table(path: Path, table: str) -> dict[str, Record]:
    data = read_json(path, f"nuScenes table '{table}'", f"missing nuScenes table '{table}'")
    if not isinstance(data, list):
        raise GraphsimInputError(f"{path}: table '{table}' must be a JSON list of records")
    records: dict[str, Record] = {}
    for i, record in enumerate(data):
        if not isinstance(record, dict):
            raise GraphsimInputError(f"{path}: record {i} is not a JSON object")
        missing = [k for k in TABLE_FIELDS[table] if k not in record]
        if missing:
            raise GraphsimInputError(
                f"{path}: record {i} (token '{record.get('token', '?')}') lacks field(s) {', '.join(missing)}"
            )
        token = record["token"]
        if token in records:
            raise GraphsimInputError(f"{path}: record {i} repeats token '{token}'")
        records[token] = record
    return records


def load_tables(root: str | Path) -> NuScenesTables:
    """Read and validate the 13 tables of a version folder.

    Raises:
        GraphsimInputError: A missing or unreadable table, a record without a required field,
            a duplicate token, or a token link to a record that does not exist.
    """
    root = Path(root)
    if not root.is_dir():
        raise GraphsimInputError(f"{root}: nuScenes version folder not found")
    tables = {name: _read_table(root / f"{name}.json", name) for name in TABLE_FIELDS}
    for (table, field), target in LINKS.items():
        targets = tables[target]
        for token, record in tables[table].items():
            value = record[field]
            if value == "" and field in OPTIONAL_LINKS:
                continue
            if value not in targets:
                raise GraphsimInputError(
                    f"{root / (table + '.json')}: record '{token}': field '{field}' refers to missing "
                    f"{target} token '{value}'"
                )
    for token, record in tables["map"].items():
        for log_token in record["log_tokens"]:
            if log_token not in tables["log"]:
                raise GraphsimInputError(
                    f"{root / 'map.json'}: record '{token}': field 'log_tokens' refers to missing log '{log_token}'"
                )
    for token, record in tables["sample_annotation"].items():
        for attr in record["attribute_tokens"]:
            if attr not in tables["attribute"]:
                raise GraphsimInputError(
                    f"{root / 'sample_annotation.json'}: record '{token}': field 'attribute_tokens' refers to "
                    f"missing attribute '{attr}'"
                )
    return NuScenesTables(root=root, tables=tables)


def _linked_chain(
    tables: NuScenesTables, table: str, first_token: str, owner_field: str, owner_token: str, where: str
) -> list[Record]:
    """Records of ``table`` from ``first_token`` along ``next``, each owned by ``owner_token``.

    Raises:
        GraphsimInputError: No first token, a cycle, a record of another owner, or a prev link that
            does not point back.
    """
    chain: list[Record] = []
    seen: set[str] = set()
    token, prev = first_token, ""
    while token:
        if token in seen:
            raise GraphsimInputError(f"{where}: {table} chain loops at '{token}'")
        seen.add(token)
        record = tables.get(table, token, where)
        rec = f"{tables.file(table)}: record '{token}'"
        if record[owner_field] != owner_token:
            raise GraphsimInputError(f"{rec}: field '{owner_field}' is '{record[owner_field]}', not its owner's")
        if record["prev"] != prev:
            raise GraphsimInputError(f"{rec}: field 'prev' is '{record['prev']}', expected '{prev}'")
        chain.append(record)
        prev, token = token, record["next"]
    if not chain:
        raise GraphsimInputError(f"{where}: empty {table} chain (no first token)")
    return chain


def scene_samples(tables: NuScenesTables, scene: Record) -> list[Record]:
    """A scene's keyframe samples in time order, following first_sample_token / next.

    Raises:
        GraphsimInputError: A sample of another scene in the chain, a prev link that does not
            point back, a cycle, or timestamps that do not increase.
    """
    where = f"{tables.file('scene')}: scene '{scene['token']}' ({scene['name']})"
    samples = _linked_chain(tables, "sample", scene["first_sample_token"], "scene_token", scene["token"], where)
    for sample, before in zip(samples[1:], samples, strict=False):
        if sample["timestamp"] <= before["timestamp"]:
            raise GraphsimInputError(
                f"{tables.file('sample')}: record '{sample['token']}': field 'timestamp' {sample['timestamp']} "
                f"is not after the previous sample's {before['timestamp']} (timestamps out of order)"
            )
    if samples[-1]["token"] != scene["last_sample_token"]:
        raise GraphsimInputError(f"{where}: field 'last_sample_token' is not the end of its sample chain")
    return samples


def instance_chain(tables: NuScenesTables, instance: Record) -> list[Record]:
    """An instance's annotations in order, following first_annotation_token / next.

    Raises:
        GraphsimInputError: An annotation of another instance, a prev link that does not
            point back, a cycle, a chain that does not end at last_annotation_token, or a
            length that differs from nbr_annotations.
    """
    where = f"{tables.file('instance')}: record '{instance['token']}'"
    chain = _linked_chain(
        tables, "sample_annotation", instance["first_annotation_token"], "instance_token", instance["token"], where
    )
    if chain[-1]["token"] != instance["last_annotation_token"]:
        raise GraphsimInputError(f"{where}: field 'last_annotation_token' is not the end of its annotation chain")
    if len(chain) != instance["nbr_annotations"]:
        raise GraphsimInputError(
            f"{where}: field 'nbr_annotations' is {instance['nbr_annotations']} but the chain has {len(chain)}"
        )
    return chain
