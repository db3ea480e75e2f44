#!/usr/bin/env python3
"""Reads a Lanelet2 map of `bevgraph export-map` with the lanelet2 package itself and checks it
against the GeoJSON export of the same scene (the lanes' own samples and successors).

    lanelet2_check.py MAP.osm MAP.geojson LAT LON

Prints JSON: the loader's errors, the lanelets by their `bevgraph:lane` tag, the successor
edges of the GeoJSON file that Lanelet2's routing graph (German traffic rules, vehicles) has
and those it lacks, the routing graph's other successor pairs, the routing graph's own
validity messages, and how far each lanelet's centerline (as Lanelet2 computes it from the
two boundaries) lies from our centerline at most (metres, both ways). Needs `lanelet2`
(PyPI; the tests use .cache/venv-lanelet2).
"""

import json
import sys

import lanelet2
from lanelet2.io import Origin
from lanelet2.projection import LocalCartesianProjector
from map_compare import apart


def main(osm, geojson, lat, lon):
    projector = LocalCartesianProjector(Origin(lat, lon))
    lanelet_map, errors = lanelet2.io.loadRobust(osm, projector)
    rules = lanelet2.traffic_rules.create(
        lanelet2.traffic_rules.Locations.Germany, lanelet2.traffic_rules.Participants.Vehicle
    )
    graph = lanelet2.routing.RoutingGraph(lanelet_map, rules)
    lanelets = {int(ll.attributes["bevgraph:lane"]): ll for ll in lanelet_map.laneletLayer}

    with open(geojson) as f:
        features = [x for x in json.load(f)["features"] if x["properties"]["kind"] == "lane"]
    ours = {}
    edges = set()
    for feat in features:
        i = feat["properties"]["id"]
        # Our samples in the same local frame, through the same projector.
        pts = []
        for lon_, lat_ in feat["geometry"]["coordinates"]:
            p = projector.forward(lanelet2.core.GPSPoint(lat_, lon_, 0.0))
            pts.append((p.x, p.y))
        ours[i] = pts
        edges |= {(i, j) for j in feat["properties"]["successors"]}

    routed = set()
    for i, ll in lanelets.items():
        routed |= {(i, int(f.attributes["bevgraph:lane"])) for f in graph.following(ll)}

    deviation = {}
    for i, ll in lanelets.items():
        deviation[str(i)] = apart([(p.x, p.y) for p in ll.centerline], ours[i])

    json.dump(
        {
            "errors": [str(e) for e in errors],
            "lanelets": sorted(lanelets),
            "geojson_lanes": sorted(ours),
            "edges_found": sorted(edges & routed),
            "edges_missing": sorted(edges - routed),
            "extra_routing_edges": sorted(routed - edges),
            "routing_graph_messages": [str(m) for m in graph.checkValidity()],
            "can_pass": all(rules.canPass(ll) for ll in lanelets.values()),
            "centerline_deviation_m": deviation,
        },
        sys.stdout,
        indent=1,
    )
    print()


if __name__ == "__main__":
    if len(sys.argv) != 5:
        sys.exit(__doc__)
    main(sys.argv[1], sys.argv[2], float(sys.argv[3]), float(sys.argv[4]))
