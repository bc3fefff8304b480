"""Tiny hand-built SUMO scenarios for the simulator's tests (seconds of simulated time).

A four-arm junction J at (100, 0) with arms to W (0, 0), E (200, 0), N (100, 100), S (100, -100):
two-way one-lane streets with sidewalks and prioritised crossings on every arm. The ego ("ego",
a slow car) drives W → J → E. Pedestrians:

- ``cross_front``: crosses the east arm (on the ego's route, ahead of it) → crossing.
- ``cross_side``: crosses the north arm (a road the ego never takes), in its front view → not crossing.
- ``cross_behind``: waits on the west arm's sidewalk near J, in the ego's front view, and crosses the
  west arm once the ego has passed → not crossing.
- ``curb``: stands at the kerb beside the east-arm crossing for 20 s, then walks away → not crossing.
"""

from __future__ import annotations

from pathlib import Path

from graphsim.tools.sim.network import netconvert

NODES = """<nodes>
  <node id="W" x="0" y="0" type="priority"/>
  <node id="J" x="100" y="0" type="priority"/>
  <node id="E" x="200" y="0" type="priority"/>
  <node id="N" x="100" y="100" type="priority"/>
  <node id="S" x="100" y="-100" type="priority"/>
</nodes>
"""

_ARMS = ("W", "E", "N", "S")
EDGES = (
    "<edges>\n"
    + "".join(
        f'  <edge id="{a}{b}" from="{a}" to="{b}" numLanes="1" speed="13.89" sidewalkWidth="2.0"/>\n'
        for arm in _ARMS
        for a, b in ((arm, "J"), ("J", arm))
    )
    + "</edges>\n"
)
CONNECTIONS = (
    "<connections>\n"
    + "".join(f'  <crossing node="J" edges="{arm}J J{arm}" priority="true"/>\n' for arm in _ARMS)
    + "</connections>\n"
)

ROUTES = """<routes>
  <vType id="slowcar" vClass="passenger" length="4.50" width="1.80" height="1.50" maxSpeed="5" sigma="0"/>
  <vType id="walker" vClass="pedestrian" speedDev="0"/>
  <vehicle id="ego" type="slowcar" depart="0" departPos="0" departSpeed="5"><route edges="WJ JE"/></vehicle>
  <person id="cross_behind" type="walker" depart="0" departPos="85">
    <stop lane="WJ_0" endPos="85" duration="24"/><walk from="WJ" to="JW" arrivalPos="5"/>
  </person>
  <person id="curb" type="walker" depart="0" departPos="2.0">
    <stop lane="JE_0" endPos="2.0" duration="20"/><walk edges="JE" arrivalPos="60"/>
  </person>
  <person id="cross_front" type="walker" depart="12" departPos="1.0"><walk from="JE" to="EJ" arrivalPos="80"/></person>
  <person id="cross_side" type="walker" depart="12" departPos="1.0"><walk from="JN" to="NJ" arrivalPos="80"/></person>
</routes>
"""

SUMOCFG = """<configuration>
  <input>
    <net-file value="junction.net.xml"/>
    <route-files value="routes.rou.xml"/>
  </input>
  <time>
    <begin value="0"/>
    <end value="{end}"/>
    <step-length value="{step}"/>
  </time>
</configuration>
"""


def build_junction(out_dir: Path) -> tuple[Path, Path]:
    """Write the junction network and its demand; returns ``(net, routes)``."""
    net = netconvert(NODES, EDGES, CONNECTIONS, out_dir, "junction", seed=1)
    routes = out_dir / "routes.rou.xml"
    routes.write_text(ROUTES)
    return net, routes


def write_sumocfg(out_dir: Path, end_s: float = 45.0, step_s: float = 0.2) -> Path:
    """Write the junction scenario as a ``.sumocfg`` (with a step length graphsim must override)."""
    build_junction(out_dir)
    cfg = out_dir / "junction.sumocfg"
    cfg.write_text(SUMOCFG.format(end=end_s, step=step_s))
    return cfg
