"""SUMO worlds written by the project's own code: plain XML (nodes, edges, connections) turned into a ``.net.xml``
by SUMO's ``netconvert``, plus a routes file (vehicle types, vehicles) and a ``.sumocfg`` that names both.

Conventions are SUMO's: positions are the vehicle's front bumper along its lane (m), lengths and gaps in m,
speeds in m/s, ``minGap`` the standstill gap the car-following model keeps, ``tau`` its desired time headway (s).
Networks are built without internal junction lanes (``--no-internal-links``): a vehicle crosses a node in one
step, so an edge's length is the road's length.
"""

from __future__ import annotations

import math
import subprocess
from dataclasses import dataclass, field
from pathlib import Path
from xml.sax.saxutils import quoteattr

from control.errors import ControlError
from control.infra.atomic import atomic_write
from control.sumo import api


@dataclass(frozen=True)
class Node:
    id: str
    x_m: float
    y_m: float


@dataclass(frozen=True)
class Edge:
    id: str
    from_node: str
    to_node: str
    lanes: int = 1
    speed_mps: float = 40.0
    shape: tuple[tuple[float, float], ...] = ()  # polyline from node to node; () = straight


@dataclass(frozen=True)
class Connection:
    from_edge: str
    to_edge: str
    from_lane: int
    to_lane: int


@dataclass(frozen=True)
class VType:
    """A SUMO vehicle type (``carFollowModel`` Krauss, IDM, ACC, CACC, ...; ``params`` are the model's extra
    attributes, e.g. ``sigma``)."""

    id: str
    car_follow_model: str = "Krauss"
    length_m: float = 5.0
    min_gap_m: float = 2.5
    accel_mps2: float = 2.6
    decel_mps2: float = 4.5
    emergency_decel_mps2: float = 9.0
    max_speed_mps: float = 55.55
    tau_s: float = 1.0
    color: str = "1,1,0"
    params: tuple[tuple[str, str], ...] = ()


@dataclass(frozen=True)
class Vehicle:
    id: str
    vtype: str
    edges: tuple[str, ...]
    depart_s: float = 0.0
    depart_pos_m: float | str = "base"
    depart_speed_mps: float | str = 0.0
    depart_lane: int | str = 0
    repeat: int = 0  # the route driven this many more times (a ring)
    checks: bool = True  # insertionChecks: false = placed where asked, whatever the gap


@dataclass(frozen=True)
class World:
    """A network and its traffic: written by :func:`write_world` into a folder."""

    name: str
    nodes: tuple[Node, ...]
    edges: tuple[Edge, ...]
    vtypes: tuple[VType, ...]
    vehicles: tuple[Vehicle, ...]
    connections: tuple[Connection, ...] = ()
    flows: tuple[str, ...] = field(default=())  # extra XML lines for the routes file (e.g. <flow .../>)


def _num(x: float) -> str:
    return f"{x:.6f}".rstrip("0").rstrip(".")


def nodes_xml(world: World) -> str:
    rows = [f'  <node id="{n.id}" x="{_num(n.x_m)}" y="{_num(n.y_m)}" type="priority"/>' for n in world.nodes]
    return "<nodes>\n" + "\n".join(rows) + "\n</nodes>\n"


def edges_xml(world: World) -> str:
    rows = []
    for e in world.edges:
        attrs = {"id": e.id, "from": e.from_node, "to": e.to_node, "numLanes": e.lanes, "speed": _num(e.speed_mps)}
        if e.shape:
            attrs["shape"] = " ".join(f"{_num(x)},{_num(y)}" for x, y in e.shape)
        rows.append("  <edge " + " ".join(f"{k}={quoteattr(str(v))}" for k, v in attrs.items()) + "/>")
    return "<edges>\n" + "\n".join(rows) + "\n</edges>\n"


def connections_xml(world: World) -> str:
    rows = [
        f'  <connection from="{c.from_edge}" to="{c.to_edge}" fromLane="{c.from_lane}" toLane="{c.to_lane}"/>'
        for c in world.connections
    ]
    return "<connections>\n" + "\n".join(rows) + "\n</connections>\n"


def routes_xml(world: World) -> str:
    rows = []
    for t in world.vtypes:
        attrs = {
            "id": t.id,
            "carFollowModel": t.car_follow_model,
            "length": _num(t.length_m),
            "minGap": _num(t.min_gap_m),
            "accel": _num(t.accel_mps2),
            "decel": _num(t.decel_mps2),
            "emergencyDecel": _num(t.emergency_decel_mps2),
            "maxSpeed": _num(t.max_speed_mps),
            "tau": _num(t.tau_s),
            "color": t.color,
            **dict(t.params),
        }
        rows.append("  <vType " + " ".join(f"{k}={quoteattr(str(v))}" for k, v in attrs.items()) + "/>")
    for v in sorted(world.vehicles, key=lambda v: v.depart_s):  # SUMO wants vehicles sorted by departure
        attrs = {
            "id": v.id,
            "type": v.vtype,
            "depart": _num(v.depart_s),
            "departPos": v.depart_pos_m if isinstance(v.depart_pos_m, str) else _num(v.depart_pos_m),
            "departSpeed": v.depart_speed_mps if isinstance(v.depart_speed_mps, str) else _num(v.depart_speed_mps),
            "departLane": str(v.depart_lane),
        }
        if not v.checks:
            attrs["insertionChecks"] = "none"
        route = f'<route edges="{" ".join(v.edges)}"' + (f' repeat="{v.repeat}"' if v.repeat else "") + "/>"
        rows.append(
            "  <vehicle " + " ".join(f"{k}={quoteattr(str(x))}" for k, x in attrs.items()) + f">{route}</vehicle>"
        )
    rows.extend("  " + line for line in world.flows)
    return "<routes>\n" + "\n".join(rows) + "\n</routes>\n"


def sumocfg_xml(net: str, routes: str) -> str:
    return (
        "<configuration>\n"
        f'  <input><net-file value="{net}"/><route-files value="{routes}"/></input>\n'
        "</configuration>\n"
    )


def write_world(world: World, folder: Path) -> Path:
    """Write ``world`` into ``folder`` (netconvert builds the network); returns the ``.sumocfg`` path."""
    folder.mkdir(parents=True, exist_ok=True)
    stem = world.name
    atomic_write(folder / f"{stem}.nod.xml", nodes_xml(world))
    atomic_write(folder / f"{stem}.edg.xml", edges_xml(world))
    cmd = [
        api.binary("netconvert"),
        "--xml-validation",
        "never",
        "--node-files",
        str(folder / f"{stem}.nod.xml"),
        "--edge-files",
        str(folder / f"{stem}.edg.xml"),
        "--no-internal-links",
        "true",
        "--no-turnarounds",
        "true",
        "--offset.disable-normalization",
        "true",
        "--output-file",
        str(folder / f"{stem}.net.xml"),
        "--no-warnings",
        "true",
    ]
    if world.connections:
        atomic_write(folder / f"{stem}.con.xml", connections_xml(world))
        cmd[-4:-4] = ["--connection-files", str(folder / f"{stem}.con.xml")]
    done = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if done.returncode != 0:
        tail = (done.stderr or done.stdout).strip().splitlines()
        raise ControlError(f"netconvert failed on {stem}: {tail[-1] if tail else done.returncode}")
    atomic_write(folder / f"{stem}.rou.xml", routes_xml(world))
    cfg = folder / f"{stem}.sumocfg"
    atomic_write(cfg, sumocfg_xml(f"{stem}.net.xml", f"{stem}.rou.xml"))
    return cfg


def ring_nodes_edges(
    circumference_m: float, n_edges: int = 4, speed_mps: float = 30.0, points_per_edge: int = 16
) -> tuple[tuple[Node, ...], tuple[Edge, ...]]:
    """A one-lane circle of ``circumference_m`` (measured along the polyline of ``n_edges`` arcs)."""
    # polygon of m = n_edges * points_per_edge sides with perimeter C: radius C / (2 m sin(pi / m))
    m = n_edges * points_per_edge
    radius = circumference_m / (2.0 * m * math.sin(math.pi / m))

    def pt(i: int) -> tuple[float, float]:
        ang = 2.0 * math.pi * i / m
        return radius * math.cos(ang), radius * math.sin(ang)

    nodes = tuple(Node(f"n{j}", *pt(j * points_per_edge)) for j in range(n_edges))
    edges = tuple(
        Edge(
            f"e{j}",
            f"n{j}",
            f"n{(j + 1) % n_edges}",
            speed_mps=speed_mps,
            shape=tuple(pt(j * points_per_edge + i) for i in range(points_per_edge + 1)),
        )
        for j in range(n_edges)
    )
    return nodes, edges
