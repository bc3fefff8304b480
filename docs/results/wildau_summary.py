"""The Wildau real-city set: per-row statistics and paired differences of ``graphsim eval`` reports.

``python docs/results/wildau_summary.py DIR OUT_JSON`` reads every ``ROW-sSEED.json`` in ``DIR``
(``graphsim eval RUN --data WILDAU --split all --out DIR/ROW-sSEED.json``) and writes, per row, the mean,
sample standard deviation and count of ROC-AUC, PR-AUC, precision, recall and ECE at each run's stored
threshold, and the ROC-AUC / PR-AUC differences paired by seed for :data:`PAIRS`.
"""

from __future__ import annotations

import json
import re
import statistics
import sys
from pathlib import Path

METRICS = ("roc_auc", "average_precision", "precision", "recall", "ece")
# (row, against): the rows compared seed by seed
PAIRS = (
    ("scene_path_ema", "sstgcnn"),
    ("scene_path_ema", "complete"),
    ("scene_path_ema", "scene_path"),
    ("scene_path_ema_mirror", "scene_path_ema"),
    ("grid_path_ema_mirror", "grid_path_ema"),
    ("scene_path_ema_mirror_side", "scene_path_ema"),
    ("scene_path_ema_mirror_side", "scene_path_ema_mirror"),
    ("scene28_path_ema", "scene_path_ema"),
    ("scene28_path_ema", "sstgcnn"),
    ("scene56_path_ema", "scene28_path_ema"),
    ("scene56_path_ema", "sstgcnn"),
)
_NAME = re.compile(r"(?P<row>.+)-s(?P<seed>\d+)\.json")


def _stats(values: list[float]) -> list[float]:
    """[mean, sample std (0 for one value), count]."""
    return [statistics.fmean(values), statistics.stdev(values) if len(values) > 1 else 0.0, len(values)]


def read_reports(folder: Path) -> dict[str, dict[int, dict]]:
    """{row: {seed: metrics}} of every ``ROW-sSEED.json`` in ``folder``."""
    rows: dict[str, dict[int, dict]] = {}
    for path in sorted(folder.glob("*.json")):
        match = _NAME.fullmatch(path.name)
        if match is None:
            continue
        try:
            metrics = json.loads(path.read_text())["metrics"]
            record = {key: float(metrics[key]) for key in (*METRICS, "num_positive", "num_samples")}
        except (OSError, ValueError, KeyError, TypeError) as err:
            raise SystemExit(f"{path}: not a graphsim eval report ({type(err).__name__}: {err})") from None
        rows.setdefault(match["row"], {})[int(match["seed"])] = record
    if not rows:
        raise SystemExit(f"{folder}: no ROW-sSEED.json eval report")
    return rows


def summarise(rows: dict[str, dict[int, dict]]) -> dict:
    summary = {
        row: {"seeds": sorted(seeds), **{key: _stats([seeds[s][key] for s in sorted(seeds)]) for key in METRICS}}
        for row, seeds in rows.items()
    }
    paired = {}
    for row, against in PAIRS:
        common = sorted(set(rows.get(row, {})) & set(rows.get(against, {})))
        if common:
            paired[f"{row} - {against}"] = {
                "seeds": common,
                **{
                    key: _stats([rows[row][s][key] - rows[against][s][key] for s in common])
                    for key in ("roc_auc", "average_precision")
                },
            }
    return {"runs": rows, "summary": summary, "paired": paired}


def main(argv: list[str]) -> int:
    if len(argv) != 2:
        print(__doc__, file=sys.stderr)
        return 2
    out = summarise(read_reports(Path(argv[0])))
    Path(argv[1]).write_text(json.dumps(out, indent=1, sort_keys=True) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
