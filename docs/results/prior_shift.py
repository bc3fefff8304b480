"""What the prior shift would do to calibration away from the training base rate: ``prior-shift.json``.

``python docs/results/prior_shift.py RUN OUT_JSON NAME=DATA_DIR ...`` scores every window of each DATA_DIR with
the run's network and its Platt map (fitted at the validation base rate π, ``metrics.json``), and reports the
expected calibration error (10 bins) as shipped and with the logit moved by logit(π′) − logit(π), π′ the set's own
positive rate: an oracle, since a deployment would have to know or estimate π′. Ranking metrics do not change.
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.train.eval.calibration import expected_calibration_error
from graphsim.train.eval.evaluate import raw_logits
from graphsim.train.fit.calibration import LogitCalibration, sigmoid


def _logit(p: float) -> float:
    return math.log(p / (1.0 - p))


def main(argv: list[str]) -> int:
    if len(argv) < 3:
        print(__doc__, file=sys.stderr)
        return 2
    run, out = Path(argv[0]), Path(argv[1])
    sets = []
    for spec in argv[2:]:
        name, sep, data = spec.partition("=")
        if not sep or not name or not Path(data).is_dir():
            raise SystemExit(f"{spec}: expected NAME=DATA_DIR with an existing folder")
        sets.append((name, Path(data)))
    metrics = run / "metrics.json"
    try:
        calibration = LogitCalibration.from_json_dict(json.loads(metrics.read_text())["calibration"], str(metrics))
    except (OSError, ValueError, KeyError, GraphsimInputError) as err:
        raise SystemExit(f"{metrics}: no calibration ({type(err).__name__}: {err})") from None
    base_rate = calibration.positive_rate
    if not 0.0 < base_rate < 1.0:
        raise SystemExit(f"{metrics}: calibration '{calibration.method.value}' records no base rate")
    report = {
        "run": run.name,
        "scale": calibration.scale,
        "bias": calibration.bias,
        "calibration_positive_rate": base_rate,
        "sets": {},
    }
    for name, data in sets:
        labels, logits = raw_logits(run, data, None)
        calibrated = calibration.logits(logits)
        rate = float(labels.mean())
        shifted = calibrated + _logit(rate) - _logit(base_rate)
        report["sets"][name] = {
            "windows": int(labels.size),
            "positive": int(labels.sum()),
            "positive_rate": rate,
            "ece": expected_calibration_error(labels, sigmoid(calibrated)),
            "ece_prior_shifted": expected_calibration_error(labels, sigmoid(shifted)),
        }
    out.write_text(json.dumps(report, indent=1, sort_keys=True) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
