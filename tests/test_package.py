"""Packaging: the wheel's contents, the runtime's import footprint, the CLI on the base install."""

import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]

BLOCK_HEAVY = """
import sys
class _Block:
    def find_spec(self, name, path=None, target=None):
        if name.split('.')[0] in {'torch', 'sklearn', 'libsumo', 'sumolib', 'onnx', 'pyarrow', 'matplotlib'}:
            raise ModuleNotFoundError('blocked for this test: ' + name, name=name)  # as a missing module does
        return None
sys.meta_path.insert(0, _Block())
"""


@pytest.mark.parametrize(
    "module",
    [
        "graphsim.runtime",
        "graphsim.runtime.preprocessing.preprocessor",
        "graphsim.runtime.io.mcap_log",
        "graphsim.runtime.apps.cli",
        "graphsim.runtime.inference.predictor",
        "graphsim.runtime.common.timing",
        "graphsim.runtime.apps.annotate",
        "graphsim.runtime.apps.annotate_cli",
        "graphsim.runtime.io.foxglove_scene",
        "graphsim.tools.demo.demo",
        "graphsim.tools.demo.cli",
        "graphsim.runtime.apps.stream",
        "graphsim.runtime.apps.stream_cli",
        "graphsim.runtime.apps.replay",
        "graphsim.runtime.apps.replay_cli",
        "graphsim.runtime.io.zenoh_keys",
    ],
)
def test_runtime_imports_without_heavy_dependencies(module):
    code = BLOCK_HEAVY + f"import {module}\nprint('ok')"
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == "ok"


def test_cli_help_works_without_heavy_dependencies():
    code = BLOCK_HEAVY + "from graphsim.runtime.apps.cli import main\nraise SystemExit(main(['--help']))"
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr
    for sub in ("sim", "convert", "train", "eval", "export", "annotate", "replay", "bench", "demo"):
        assert f"  {sub} " in result.stdout


def test_cli_rejects_unknown_subcommand():
    result = subprocess.run(
        [sys.executable, "-m", "graphsim.runtime.apps.cli", "frobnicate"], capture_output=True, text=True, timeout=60
    )
    assert result.returncode == 2
    assert "frobnicate" in result.stderr


def test_wheel_contains_all_four_packages(tmp_path):
    result = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-w", str(tmp_path), str(REPO)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert result.returncode == 0, result.stderr[-2000:]
    (wheel,) = tmp_path.glob("graphsim-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    for package in ("runtime", "train", "export", "tools"):
        assert f"graphsim/{package}/__init__.py" in names
    assert "graphsim/runtime/proto/graphsim_pb2.py" in names
    assert "graphsim/runtime/proto/graphsim.proto" in names
    assert "graphsim/runtime/ros2/msg/graphsim_msgs/msg/CrossingPredictions.msg" in names
    assert not any(name.startswith("tests/") for name in names)


@pytest.mark.parametrize(
    ("args", "extra"),
    [
        (["train", "--data", "{tmp}", "--out", "{tmp}/run"], "train"),
        (["export", "{tmp}/run", "-o", "{tmp}/m.onnx"], "train"),
        (["sim", "--out", "{tmp}/sim", "--scenes", "1"], "sim"),
        (["convert", "av2", "{tmp}/log", "--out", "{tmp}/av2"], "convert"),
    ],
    ids=["train", "export", "sim", "convert"],
)
def test_subcommand_with_a_missing_extra_names_the_extra(tmp_path, args, extra):
    log = tmp_path / "log"
    (log / "map").mkdir(parents=True)
    for name in ("annotations.feather", "city_SE3_egovehicle.feather", "map/log_map_archive_x.json"):
        (log / name).write_bytes(b"")
    argv = [a.format(tmp=tmp_path) for a in args]
    code = BLOCK_HEAVY + f"from graphsim.runtime.apps.cli import main\nraise SystemExit(main({argv!r}))"
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert result.returncode == 3, result.stderr
    assert f"graphsim[{extra}]" in result.stderr
    assert "Traceback" not in result.stderr


# the package's tiers, lowest first: a module may import its own tier and the ones before it
TIERS = ("runtime", "train", "export", "tools")


def _graphsim_imports(path: Path) -> set[str]:
    """The ``graphsim.*`` modules a source file imports, at the top or inside functions."""
    import ast

    found = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names if a.name.startswith("graphsim."))
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and (node.module or "").startswith("graphsim."):
            found.add(node.module)
    return found


def test_tiers_import_only_downward():
    root = Path(__file__).resolve().parents[1]
    upward = []
    for tier in TIERS:
        for path in sorted((root / tier).rglob("*.py")):
            for module in sorted(_graphsim_imports(path)):
                target = module.split(".")[1]
                if target in TIERS and TIERS.index(target) > TIERS.index(tier):
                    upward.append(f"{path.relative_to(root)} imports {module}")
    assert upward == []
