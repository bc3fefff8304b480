"""A small OpenStreetMap extract, written here and imported with ``netconvert`` the way OSM networks are.

A 3 x 3 grid of streets about 110 m apart near (52.5 N, 13.4 E): east-west residential streets and
north-south secondary roads with two lanes per direction, a signalised centre junction, a
residential stub from the north-east corner that ends in a dead end, a zebra crossing in the middle
of the southern street and a footway reaching the northern street; sidewalks tagged on every street.
"""

from __future__ import annotations

import subprocess
from pathlib import Path

from graphsim.tools.sim.network import sumo_binary, sumo_environment

LAT0, LON0 = 52.5, 13.4
DLAT, DLON = 0.001, 0.0016  # ~111 m, ~108 m


def _node(node_id: int, lat: float, lon: float, tags: dict[str, str] | None = None) -> str:
    body = "".join(f'<tag k="{k}" v="{v}"/>' for k, v in (tags or {}).items())
    return f'  <node id="{node_id}" version="1" lat="{lat:.7f}" lon="{lon:.7f}">{body}</node>'


def _way(way_id: int, refs: list[int], tags: dict[str, str]) -> str:
    nds = "".join(f'<nd ref="{r}"/>' for r in refs)
    body = "".join(f'<tag k="{k}" v="{v}"/>' for k, v in tags.items())
    return f'  <way id="{way_id}" version="1">{nds}{body}</way>'


def osm_xml() -> str:
    """The extract as OSM XML."""
    grid = {(i, j): 10 + 3 * j + i for i in range(3) for j in range(3)}
    lines = [
        _node(nid, LAT0 + j * DLAT, LON0 + i * DLON, {"highway": "traffic_signals"} if (i, j) == (1, 1) else None)
        for (i, j), nid in sorted(grid.items(), key=lambda kv: kv[1])
    ]
    lines.append(_node(40, LAT0, LON0 + 0.5 * DLON, {"highway": "crossing", "crossing": "zebra"}))
    lines.append(_node(41, LAT0 + 2 * DLAT, LON0 + 1.5 * DLON))  # where the footway meets the north street
    lines.append(_node(42, LAT0 + 2.6 * DLAT, LON0 + 1.5 * DLON))  # the footway's far end
    lines.append(_node(43, LAT0 + 2.8 * DLAT, LON0 + 2 * DLON))  # the stub's dead end
    residential = {"highway": "residential", "sidewalk": "both", "maxspeed": "30"}
    secondary = {"highway": "secondary", "lanes": "4", "sidewalk": "both", "maxspeed": "50"}
    ways = [
        _way(100, [grid[(0, 0)], 40, grid[(1, 0)], grid[(2, 0)]], residential),
        _way(101, [grid[(0, 1)], grid[(1, 1)], grid[(2, 1)]], residential),
        _way(102, [grid[(0, 2)], grid[(1, 2)], 41, grid[(2, 2)]], residential),
        *(_way(110 + i, [grid[(i, 0)], grid[(i, 1)], grid[(i, 2)]], secondary) for i in range(3)),
        _way(120, [grid[(2, 2)], 43], residential),
        _way(121, [41, 42], {"highway": "footway"}),
    ]
    return (
        '<?xml version="1.0" encoding="UTF-8"?>\n<osm version="0.6" generator="graphsim tests">\n'
        + "\n".join(lines + ways)
        + "\n</osm>\n"
    )


def build_osm_network(out_dir: Path) -> Path:
    """Write the extract and import it with ``netconvert``; returns the ``.net.xml``."""
    out_dir.mkdir(parents=True, exist_ok=True)
    osm = out_dir / "extract.osm"
    osm.write_text(osm_xml())
    net = out_dir / "osm.net.xml"
    cmd = [
        sumo_binary("netconvert"), "--osm-files", str(osm), "--output-file", str(net),
        "--osm.sidewalks", "true", "--osm.crossings", "true", "--crossings.guess", "true",
        "--walkingareas", "true", "--junctions.join", "true", "--tls.guess-signals", "true",
        "--no-warnings", "true", "--seed", "1",
    ]  # fmt: skip
    proc = subprocess.run(cmd, capture_output=True, text=True, env=sumo_environment(), check=False)
    assert proc.returncode == 0 and net.exists(), proc.stderr
    return net
