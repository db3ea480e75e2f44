#!/usr/bin/env python3
"""Checks an OpenDRIVE map of `bevgraph export-map` with ASAM's quality checker
(`asam-qc-opendrive`) and reads it back with an independent parser (`pyxodr`), against the
GeoJSON export of the same scene (our centerline samples and successors).

    opendrive_check.py MAP.xodr MAP.geojson

Prints JSON: the checker's issues (checker, level, description) and every checker's status,
the roads by name (`lane <id>`), how far each road's reference line as pyxodr samples it
lies from our centerline at most (metres, both ways), the successor edges pyxodr's road
links and direct-junction connections give, and those of the GeoJSON file. The GeoJSON
coordinates are turned into the local frame with a local tangent plane at the origin in
the GeoJSON's `bevgraph.origin` (numpy only; no geodesy package). Needs `asam-qc-opendrive`
and `pyxodr` (PyPI; the tests use .cache/venv-opendrive).
"""

import json
import math
import sys

import numpy as np
from map_compare import apart
from pyxodr.road_objects.network import RoadNetwork
from qc_baselib import Configuration, Result
from qc_opendrive import constants
from qc_opendrive.main import run_checks

A, F = 6378137.0, 1 / 298.257223563  # WGS84
E2 = F * (2 - F)


def ecef(lat, lon):
    lat, lon = math.radians(lat), math.radians(lon)
    n = A / math.sqrt(1 - E2 * math.sin(lat) ** 2)
    return np.array([n * math.cos(lat) * math.cos(lon), n * math.cos(lat) * math.sin(lon), n * (1 - E2) * math.sin(lat)])


def local(origin, lat, lon):
    lat0, lon0 = math.radians(origin[0]), math.radians(origin[1])
    d = ecef(lat, lon) - ecef(*origin)
    east = np.array([-math.sin(lon0), math.cos(lon0), 0.0])
    north = np.array([-math.sin(lat0) * math.cos(lon0), -math.sin(lat0) * math.sin(lon0), math.cos(lat0)])
    return (float(d @ east), float(d @ north))


def quality(xodr):
    config = Configuration()
    config.set_config_param("InputFile", xodr)
    config.register_checker_bundle(constants.BUNDLE_NAME)
    result = Result()
    result.register_checker_bundle(
        name=constants.BUNDLE_NAME, description="", version=constants.BUNDLE_VERSION, summary=""
    )
    run_checks(config, result)
    issues, statuses = [], {}
    for checker in result.get_checker_results(constants.BUNDLE_NAME):
        statuses[checker.checker_id] = str(checker.status)
        for issue in checker.issues:
            issues.append({"checker": checker.checker_id, "level": int(issue.level), "description": issue.description})
    return issues, statuses


def main(xodr, geojson):
    issues, statuses = quality(xodr)
    with open(geojson) as f:
        g = json.load(f)
    origin = (g["bevgraph"]["origin"]["lat"], g["bevgraph"]["origin"]["lon"])
    lanes = [x for x in g["features"] if x["properties"]["kind"] == "lane"]
    ours = {x["properties"]["id"]: [local(origin, lat, lon) for lon, lat in x["geometry"]["coordinates"]] for x in lanes}
    edges = sorted((x["properties"]["id"], j) for x in lanes for j in x["properties"]["successors"])

    network = RoadNetwork(xodr)
    roads = network.get_roads()
    lane_of = {}
    deviation = {}
    for road in roads:
        lane = int(road.road_xml.attrib["name"].split()[-1])
        lane_of[road.id] = lane
        deviation[str(lane)] = apart([tuple(p) for p in road.reference_line], ours[lane])
    links = set()
    for road in roads:
        succ = road.successor_data[0]
        if succ is not None:
            links.add((lane_of[road.id], lane_of[succ.id]))
    for junction in network.get_junctions():
        for c in junction._connection_attributes_list:
            links.add((lane_of[c["incomingRoad"]], lane_of[c["linkedRoad"]]))
    json.dump(
        {
            "issues": issues,
            "checker_status": statuses,
            "roads": sorted(lane_of.values()),
            "reference_line_deviation_m": deviation,
            "links": sorted(links),
            "geojson_edges": edges,
        },
        sys.stdout,
        indent=1,
    )
    print()


if __name__ == "__main__":
    if len(sys.argv) != 3:
        sys.exit(__doc__)
    main(sys.argv[1], sys.argv[2])
