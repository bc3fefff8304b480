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
