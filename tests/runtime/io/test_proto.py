"""The committed generated code matches the .proto it is generated from."""

import re
import subprocess
import sys
from pathlib import Path

PROTO_DIR = Path(__file__).resolve().parents[3] / "runtime" / "proto"


def _serialized_descriptor(source: str) -> str:
    match = re.search(r"AddSerializedFile\((b'.*?')\)\n", source)
    assert match, "no serialized descriptor in generated code"
    return match.group(1)


def test_generated_code_is_up_to_date(tmp_path):
    result = subprocess.run(
        [sys.executable, "-m", "grpc_tools.protoc", f"-I{PROTO_DIR}", f"--python_out={tmp_path}", "graphsim.proto"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert result.returncode == 0, result.stderr
    # compare the schema itself, not the generator's version header
    fresh = _serialized_descriptor((tmp_path / "graphsim_pb2.py").read_text())
    assert fresh == _serialized_descriptor((PROTO_DIR / "graphsim_pb2.py").read_text())
