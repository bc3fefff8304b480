"""The dataset-folder rules shared by ``graphsim sim`` and ``graphsim convert`` (runtime.io.dataset_manifest)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.runtime.io.dataset_manifest import (
    group_splits,
    label_counts,
    positive_window_rate,
    prepare_output_dir,
    read_splits,
    removing_new_logs_on_failure,
    split_files,
    split_of_file,
    split_of_index,
    split_sizes,
    summed_counts,
    write_manifest,
)
from graphsim.runtime.preprocessing.protocol import ProtocolConfig
from graphsim.runtime.proto import pb
from graphsim.train.data.config import Split
from graphsim.train.data.logs import discover_logs, read_manifest_splits

DEFAULT = (0.7, 0.15, 0.15)


@pytest.mark.parametrize(
    ("n", "fractions", "sizes"),
    [
        (0, DEFAULT, (0, 0, 0)),
        (1, DEFAULT, (1, 0, 0)),  # one log cannot be split by log: it trains
        (2, DEFAULT, (1, 0, 1)),  # two: one to test, so the data can be evaluated
        (3, DEFAULT, (1, 1, 1)),
        (8, DEFAULT, (6, 1, 1)),  # the default benchmark's 8 scenes
        (10, DEFAULT, (6, 2, 2)),  # round(1.5) == 2
        (64, DEFAULT, (44, 10, 10)),
        (3, (1.0, 0.0, 0.0), (3, 0, 0)),
        (3, (0.0, 0.0, 1.0), (0, 0, 3)),  # an evaluation-only dataset
        (3, (0.5, 0.5, 0.0), (1, 2, 0)),
    ],
)
def test_split_sizes(n, fractions, sizes):
    assert split_sizes(n, fractions) == sizes
    assert [split_of_index(i, n, fractions) for i in range(n)] == (
        ["train"] * sizes[0] + ["val"] * sizes[1] + ["test"] * sizes[2]
    )


def test_split_files_keeps_the_given_order_and_rejects_bad_shares():
    files = [f"log{i}.mcap" for i in (3, 1, 2)]
    assert split_files(files, DEFAULT) == {"train": ["log3.mcap"], "val": ["log1.mcap"], "test": ["log2.mcap"]}
    with pytest.raises(GraphsimInputError, match="sum to 1"):
        split_files(files, (0.7, 0.2, 0.2))
    with pytest.raises(GraphsimInputError, match=">= 0"):
        split_sizes(3, (1.2, -0.1, -0.1))


def test_label_counts_follow_the_protocol():
    ts = np.arange(1, 41, dtype=np.int64) * 100_000_000  # 40 frames at 10 Hz
    crossing = pb.PedestrianLabel(
        track_id="a", crossing=True, crossing_start_ns=int(ts[30]), crossing_end_ns=int(ts[35])
    )
    walker = pb.PedestrianLabel(track_id="b", front_view_start_ns=int(ts[0]), front_view_end_ns=int(ts[25]))
    unseen = pb.PedestrianLabel(track_id="c")  # never in the front view: no event, no window
    present = {"a": np.ones(40, dtype=bool), "b": np.ones(40, dtype=bool), "c": np.ones(40, dtype=bool)}
    present["b"][10:13] = False  # a dropout removes the windows that span it
    # tte 20, 18, ..., 10 frames: 6 windows per pedestrian with an event
    counts = label_counts(ts, [crossing], present.__getitem__, ProtocolConfig())
    assert (counts["positive_windows"], counts["negative_windows"]) == (6, 0)
    counts = label_counts(ts, [crossing, walker, unseen], present.__getitem__, ProtocolConfig())
    # walker windows end at frames 5, 7, 9 (11, 13, 15 touch the dropout)
    assert counts == {
        "labelled_pedestrians": 3,
        "crossing_pedestrians": 1,
        "positive_windows": 6,
        "negative_windows": 3,
    }


def test_group_splits_keeps_whole_groups_in_order_and_split_of_file_inverts_it():
    groups = [["s0/a.mcap", "s0/b.mcap"], ["s1/a.mcap"], [], ["s3/a.mcap"]]
    splits = group_splits(groups, ["train", "test", "val", "train"])
    assert splits == {"train": ["s0/a.mcap", "s0/b.mcap", "s3/a.mcap"], "val": [], "test": ["s1/a.mcap"]}
    assert split_of_file(splits) == {"s0/a.mcap": "train", "s0/b.mcap": "train", "s3/a.mcap": "train",
                                     "s1/a.mcap": "test"}  # fmt: skip
    with pytest.raises(ValueError):
        group_splits(groups, ["train"])  # one split per group


def test_summed_counts_and_positive_window_rate():
    logs = [
        {"frames": 10, "pedestrians": 2, "labelled_pedestrians": 2, "crossing_pedestrians": 1,
         "positive_windows": 3, "negative_windows": 4, "objects": 7},
        {"frames": 5, "pedestrians": 1, "labelled_pedestrians": 0, "crossing_pedestrians": 0,
         "positive_windows": 0, "negative_windows": 2, "objects": 1},
    ]  # fmt: skip
    totals = summed_counts(logs)
    assert list(totals) == ["frames", "pedestrians", "labelled_pedestrians", "crossing_pedestrians",
                            "positive_windows", "negative_windows"]  # fmt: skip
    assert totals["frames"] == 15 and totals["positive_windows"] == 3 and totals["negative_windows"] == 6
    assert summed_counts(logs, ("objects",)) == {"objects": 8}
    assert positive_window_rate(totals) == 0.3333  # 3 / 9, four places
    assert positive_window_rate({"positive_windows": 0, "negative_windows": 0}) == 0.0


def test_prepare_output_dir_refuses_a_dataset_unless_overwriting(tmp_path):
    out, logs = tmp_path / "out", tmp_path / "out" / "logs"
    prepare_output_dir(out, logs, overwrite=False)
    assert logs.is_dir()
    (logs / "old.mcap").write_bytes(b"x")
    write_manifest(out, {"splits": {"train": ["logs/old.mcap"]}})
    with pytest.raises(GraphsimInputError, match=r"already holds a dataset \(1 logs, manifest.json\).*--overwrite"):
        prepare_output_dir(out, logs, overwrite=False)
    assert (logs / "old.mcap").exists()
    prepare_output_dir(out, logs, overwrite=True)
    assert list(out.rglob("*.mcap")) == [] and not (out / "manifest.json").exists()


def test_a_failed_run_leaves_only_what_was_there(tmp_path):
    (tmp_path / "kept.mcap").write_bytes(b"x")
    with pytest.raises(RuntimeError), removing_new_logs_on_failure(tmp_path):
        (tmp_path / "new.mcap").write_bytes(b"y")
        (tmp_path / "half.mcap.partial").write_bytes(b"z")
        raise RuntimeError("scene 2 failed")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["kept.mcap"]


def test_manifest_is_written_atomically_with_sorted_keys(tmp_path):
    path = write_manifest(tmp_path, {"b": 1, "a": [2]})
    assert path.read_text() == json.dumps({"a": [2], "b": 1}, indent=2) + "\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["manifest.json"]


def test_read_splits_checks_the_manifest_and_names_it(tmp_path):
    assert read_splits(tmp_path) is None  # no manifest
    write_manifest(tmp_path, {"splits": {"train": ["a.mcap", "b.mcap"], "test": ["c.mcap"]}})
    assert read_splits(tmp_path) == {"a.mcap": "train", "b.mcap": "train", "c.mcap": "test"}
    manifest = str(tmp_path / "manifest.json")
    bad = [
        ({"splits": {"train": ["a.mcap"], "holdout": ["b.mcap"]}}, "field 'splits' has unknown split 'holdout'"),
        ({"splits": {"train": "a.mcap"}}, "field 'splits.train' must be a list of file names"),
        ({"splits": {"train": ["a.mcap"], "val": ["a.mcap"]}}, "log 'a.mcap' is listed in two splits"),
        ({"files": []}, "field 'splits' must map train/val/test to lists of log files"),
        ([1, 2], "field 'splits' must map train/val/test"),
    ]
    for doc, message in bad:
        write_manifest(tmp_path, doc)
        with pytest.raises(GraphsimInputError) as info:
            read_splits(tmp_path)
        assert str(info.value).startswith(f"{manifest}: ") and message in str(info.value)
    (tmp_path / "manifest.json").write_text("{not json")
    with pytest.raises(GraphsimInputError, match=r"manifest\.json: not readable JSON"):
        read_splits(tmp_path)
    # the trainer's reader gives the same splits, typed
    write_manifest(tmp_path, {"splits": {"val": ["v.mcap"]}})
    assert read_manifest_splits(tmp_path) == {"v.mcap": Split.VAL}


def assert_trainer_reads_manifest(data_dir: Path) -> dict[str, Split]:
    """The trainer's reader accepts the manifest and it lists every log the trainer discovers, once."""
    splits = read_manifest_splits(data_dir)
    assert splits is not None
    assert set(splits) == {p.relative_to(data_dir).as_posix() for p in discover_logs(data_dir)}
    return splits
