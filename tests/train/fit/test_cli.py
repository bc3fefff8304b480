import json

import numpy as np
import pytest

from graphsim.runtime.apps.cli import main
from graphsim.train.eval.evaluate import evaluate_model


@pytest.fixture(scope="module")
def trained_run(synth_data, tmp_path_factory):
    root = tmp_path_factory.mktemp("run")
    cache = root / "cache"
    rc = main(
        ["train", "--data", str(synth_data), "--out", str(root / "run"), "--config", "tuned", "--epochs", "1",
         "--cache-dir", str(cache), "--no-progress"]
    )  # fmt: skip
    assert rc == 0
    return root / "run", cache


def test_train_writes_a_complete_run_folder(trained_run):
    run, _ = trained_run
    for name in ("checkpoint.pt", "config.json", "history.json", "metrics.json"):
        assert (run / name).is_file(), name
    config = json.loads((run / "config.json").read_text())
    assert config["train"]["learning_rate"] == 1e-3 and config["train"]["epochs"] == 1
    assert config["preprocess"]["scales"]["speed_mps"] == pytest.approx(8.0, rel=1e-5)
    assert len(json.loads((run / "history.json").read_text())) == 1


def test_eval_of_run_equals_eval_of_its_onnx_export(trained_run, synth_data, tmp_path, capsys):
    run, cache = trained_run
    onnx_path = tmp_path / "model.onnx"
    assert main(["export", str(run), "-o", str(onnx_path)]) == 0
    rep_run, y_run, p_run = evaluate_model(run, synth_data, cache_dir=cache, progress=False)
    rep_onnx, y_onnx, p_onnx = evaluate_model(onnx_path, synth_data, cache_dir=cache, progress=False)
    assert rep_run["model_kind"] == "torch" and rep_onnx["model_kind"] == "onnx"
    assert rep_run["test_family"] == rep_onnx["test_family"] == ""  # a by-pedestrian split holds no family out
    np.testing.assert_array_equal(y_run, y_onnx)
    assert len(p_run) == 36
    np.testing.assert_allclose(p_onnx, p_run, atol=1e-5, rtol=0)
    capsys.readouterr()
    out = tmp_path / "eval.json"
    assert main(["eval", str(onnx_path), "--data", str(synth_data), "--cache-dir", str(cache), "--out", str(out),
                 "--no-progress"]) == 0  # fmt: skip
    printed = json.loads(capsys.readouterr().out)
    written = json.loads(out.read_text())
    assert printed["metrics"] == written["metrics"]
    assert written["metrics"]["num_samples"] == 36 and written["split"] == "test"


@pytest.fixture(scope="module")
def calibrated_run(synth_data, tmp_path_factory):
    """A `tuned` run on the synthetic logs with a manifest that gives them a validation split."""
    import shutil

    root = tmp_path_factory.mktemp("calibrated")
    data = root / "data"
    shutil.copytree(synth_data, data)
    splits = {"train": ["log00.mcap"], "val": ["log01.mcap"], "test": ["log02.mcap"]}
    (data / "manifest.json").write_text(json.dumps({"splits": splits}))
    cache = root / "cache"
    rc = main(
        ["train", "--data", str(data), "--out", str(root / "run"), "--config", "tuned", "--epochs", "1",
         "--cache-dir", str(cache), "--no-progress"]
    )  # fmt: skip
    assert rc == 0
    return root / "run", data, cache


def test_a_calibrated_run_exports_and_evaluates_calibrated(calibrated_run, tmp_path, capsys):
    from graphsim.train.data.config import Split
    from graphsim.train.eval import generalisation
    from graphsim.train.eval.evaluate import raw_logits
    from graphsim.train.fit.calibration import Calibration, LogitCalibration, fit_calibration

    run, data, cache = calibrated_run
    summary = json.loads((run / "metrics.json").read_text())
    stored = LogitCalibration.from_json_dict(summary["calibration"], "metrics.json")
    assert stored.method is Calibration.LOGISTIC and not stored.is_identity
    assert summary["threshold_rule"] == "val_min_precision_recall"
    # fitted on the validation split's raw logits, as the bench refits it
    val_y, val_z = raw_logits(run, data, Split.VAL, cache_dir=cache)
    assert fit_calibration(Calibration.LOGISTIC, val_y, val_z) == stored
    onnx_path = tmp_path / "model.onnx"
    assert main(["export", str(run), "-o", str(onnx_path)]) == 0
    assert json.loads(capsys.readouterr().out)["calibration"] == stored.to_json_dict()
    _, y_run, p_run = evaluate_model(run, data, cache_dir=cache, progress=False)
    _, y_onnx, p_onnx = evaluate_model(onnx_path, data, cache_dir=cache, progress=False)
    test_y, test_z = raw_logits(run, data, Split.TEST, cache_dir=cache)
    np.testing.assert_array_equal(y_run, y_onnx)
    np.testing.assert_array_equal(y_run, test_y)
    np.testing.assert_allclose(p_onnx, p_run, atol=1e-5, rtol=0)
    np.testing.assert_allclose(p_run, stored.probabilities(test_z), atol=1e-6, rtol=0)
    # the bench: one result per (calibration, rule), the ranking unchanged by the calibration
    out = tmp_path / "bench.json"
    args = ["--data", str(data), "--runs", str(run), "--rotate-deg", "--calibrations", "none", "logistic"]
    args += ["--rules", "val_max_f1", "val_min_precision_recall", "--cache-dir", str(cache), "--out", str(out)]
    assert generalisation.main([*args, "--plot", str(tmp_path / "rel.png")]) == 0
    results = json.loads(out.read_text())
    assert [(r["calibration"]["method"], r["threshold_rule"]) for r in results] == [
        ("none", "val_max_f1"), ("none", "val_min_precision_recall"),
        ("logistic", "val_max_f1"), ("logistic", "val_min_precision_recall"),
    ]  # fmt: skip
    assert results[3]["calibration"] == stored.to_json_dict()
    assert results[3]["threshold"] == pytest.approx(summary["threshold"])
    assert results[0]["test"]["roc_auc"] == pytest.approx(results[2]["test"]["roc_auc"])
    assert results[2]["val"]["nll"] < results[0]["val"]["nll"]
    assert (tmp_path / "rel.png").read_bytes()[:4] == b"\x89PNG"
    assert generalisation.main([*args, "--plot", str(tmp_path / "x.png"), "--plot-sets", "families"]) == 2
    assert "families" in capsys.readouterr().err and not (tmp_path / "x.png").exists()


def test_a_calibrated_logreg_folds_the_map_into_its_coefficients(calibrated_run, tmp_path):
    from graphsim.train.fit.calibration import Calibration, LogitCalibration
    from graphsim.train.models.logreg import LogisticModel

    _, data, cache = calibrated_run
    runs = {}
    for config in ("paper", "tuned"):  # the same seed: the same regression, uncalibrated and calibrated
        runs[config] = tmp_path / config
        args = ["train", "--data", str(data), "--out", str(runs[config]), "--model", "logreg", "--config", config]
        assert main([*args, "--cache-dir", str(cache), "--no-progress"]) == 0
    summary = json.loads((runs["tuned"] / "metrics.json").read_text())
    calibration = LogitCalibration.from_json_dict(summary["calibration"], "metrics.json")
    assert calibration.method is Calibration.LOGISTIC and not calibration.is_identity
    raw, folded = LogisticModel.load(runs["paper"]), LogisticModel.load(runs["tuned"])
    np.testing.assert_allclose(folded.coef, calibration.scale * raw.coef, rtol=1e-12)
    assert folded.intercept == pytest.approx(calibration.scale * raw.intercept + calibration.bias, rel=1e-12)
    assert folded.threshold == pytest.approx(summary["threshold"])
    _, _, p_raw = evaluate_model(runs["paper"], data, cache_dir=cache, progress=False)
    _, _, p_folded = evaluate_model(runs["tuned"], data, cache_dir=cache, progress=False)
    np.testing.assert_allclose(p_folded, calibration.probabilities(np.log(p_raw / (1 - p_raw))), atol=1e-9)


def test_logreg_run_evaluates(synth_data, tmp_path, capsys):
    run = tmp_path / "lr"
    assert main(["train", "--data", str(synth_data), "--out", str(run), "--model", "logreg", "--no-cache",
                 "--no-progress"]) == 0  # fmt: skip
    assert (run / "logreg.json").is_file() and not (run / "checkpoint.pt").exists()
    before = sorted(p.name for p in run.iterdir())
    capsys.readouterr()
    assert main(["eval", str(run), "--data", str(synth_data), "--no-cache", "--no-progress"]) == 0
    assert json.loads(capsys.readouterr().out)["model_kind"] == "logreg"
    assert sorted(p.name for p in run.iterdir()) == before, "eval without --out writes nothing beside the model"


def test_bad_input_exit_codes(synth_data, tmp_path, capsys):
    base = ["--out", str(tmp_path / "r"), "--no-cache", "--no-progress"]
    assert main(["train", "--data", str(tmp_path / "missing"), *base]) == 2
    assert "does not exist" in capsys.readouterr().err
    assert main(["train", "--data", str(synth_data), "--config", "nonsense", *base]) == 2
    bad = tmp_path / "bad.yaml"
    bad.write_text("learning_rat: 0.1\n")
    assert main(["train", "--data", str(synth_data), "--config", str(bad), *base]) == 2
    assert "learning_rat" in capsys.readouterr().err
    bad_model = tmp_path / "model.yaml"
    bad_model.write_text("lstm_hidden_size: -3\n")
    assert main(["train", "--data", str(synth_data), "--model-config", str(bad_model), *base]) == 2
    assert main(["eval", "--data", str(synth_data), "--no-cache"]) == 2  # no MODEL
    assert main(["eval", str(tmp_path / "none.onnx"), "--data", str(synth_data), "--no-cache"]) == 2
    garbage = tmp_path / "garbage.onnx"
    garbage.write_bytes(b"not a model")
    assert main(["eval", str(garbage), "--data", str(synth_data), "--no-cache"]) == 2
    assert main(["eval", str(tmp_path), "--data", str(synth_data), "--no-cache"]) == 2  # folder that is no run
    with pytest.raises(SystemExit) as exc:
        main(["train", "--data", str(synth_data)])  # --out missing: argparse usage error
    assert exc.value.code == 2


def test_tables_smoke(synth_data, tmp_path, capsys):
    out = tmp_path / "tables"
    rc = main(["eval", "--tables", "--data", str(synth_data), "--which", "sign", "--seeds", "2", "--epochs", "1",
               "--out", str(out), "--no-cache", "--no-progress"])  # fmt: skip
    assert rc == 0
    report = json.loads((out / "tables.json").read_text())
    assert set(report["variants"]) == {"complete", "sign_flipped"}
    for v in report["variants"].values():
        assert v["seeds"] == [0, 1] and len(v["per_seed"]) == 2
        assert v["mean"]["accuracy"] == pytest.approx(np.mean([m["accuracy"] for m in v["per_seed"]]))
    md = (out / "tables.md").read_text()
    assert "ImportanceSign.FLIPPED" in md and "±" in md
    for kind in ("roc", "pr"):
        assert (out / f"table_sign_{kind}.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
