"""Without the ros2 extra the runtime works, and a ROS 2 command names the extra."""

import subprocess
import sys
from pathlib import Path

from graphsim.runtime.io.mcap_log import iter_tracks, read_map
from tests.runtime.ros2.helpers import same_scene

DEMO = Path(__file__).resolve().parents[3] / "runtime" / "data" / "demo.mcap"

BLOCK_ROS2 = """
import sys
class _Block:
    def find_spec(self, name, path=None, target=None):
        if name.split('.')[0] in {'rosbags', 'mcap_ros2', 'lanelet2'}:
            raise ImportError('blocked for this test: ' + name)
        return None
sys.meta_path.insert(0, _Block())
from graphsim.runtime.apps.cli import main
raise SystemExit(main(sys.argv[1:]))
"""


def run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", BLOCK_ROS2, *args], capture_output=True, text=True, timeout=120)


def test_without_rosbags_graphsim_logs_annotate_and_bags_name_the_extra(tmp_path):
    log, bag, osm = same_scene(tmp_path, list(iter_tracks(DEMO))[:6], read_map(DEMO))
    ok = run("annotate", str(log), "-o", str(tmp_path / "v1.mcap"), "--no-progress")
    assert ok.returncode == 0, ok.stderr
    assert (tmp_path / "v1.mcap").is_file()
    missing = run("annotate", str(bag), "--map", str(osm), "-o", str(tmp_path / "r.mcap"), "--no-progress")
    assert missing.returncode == 1
    assert "'rosbags' is not installed; install it with: pip install 'graphsim[ros2]'" in missing.stderr
    assert not list(tmp_path.glob("r.mcap*"))
