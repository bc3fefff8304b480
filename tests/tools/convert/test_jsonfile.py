import pytest

from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.tools.convert.jsonfile import read_json


def test_reads_json(tmp_path):
    path = tmp_path / "a.json"
    path.write_text('{"lanes": [1, 2]}')
    assert read_json(path, "map", "map file not found") == {"lanes": [1, 2]}


@pytest.mark.parametrize(
    ("content", "match"),
    [
        (None, r"a\.json: map file not found$"),
        ("{trunc", r"a\.json: unreadable map: "),
        (b"\xff\xfe", "unreadable map"),
    ],
    ids=["missing", "truncated", "not-utf8"],
)
def test_bad_file_names_it(tmp_path, content, match):
    path = tmp_path / "a.json"
    if isinstance(content, str):
        path.write_text(content)
    elif isinstance(content, bytes):
        path.write_bytes(content)
    with pytest.raises(GraphsimInputError, match=match):
        read_json(path, "map", "map file not found")
