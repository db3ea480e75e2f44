#!/usr/bin/env python3
"""Draws a Lanelet2 map of `bevgraph export-map` from the geometry the lanelet2 package
itself reads: every lanelet's two boundaries (grey) and the centerline Lanelet2 computes
from them (coloured), with a dot where its routing graph says one lanelet follows another.
The frame is the map's local one (metres, x east, y north: the scene's BEV), drawn over the
paper's ROI so that the picture sits beside `bevgraph viz`'s drawing of the same scene.

    lanelet2_picture.py MAP.osm LAT LON OUT.png

Needs `lanelet2` and `matplotlib` (PyPI).
"""

import sys

import lanelet2
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from lanelet2.io import Origin  # noqa: E402
from lanelet2.projection import LocalCartesianProjector  # noqa: E402


def main(osm, lat, lon, out):
    lanelet_map, errors = lanelet2.io.loadRobust(osm, LocalCartesianProjector(Origin(lat, lon)))
    if errors:
        sys.exit(f"{osm}: {errors}")
    rules = lanelet2.traffic_rules.create(
        lanelet2.traffic_rules.Locations.Germany, lanelet2.traffic_rules.Participants.Vehicle
    )
    graph = lanelet2.routing.RoutingGraph(lanelet_map, rules)
    fig, ax = plt.subplots(figsize=(4, 4), dpi=100)
    fig.subplots_adjust(0, 0, 1, 1)
    ax.set_facecolor("#2a2d34")
    colours = plt.get_cmap("tab10")
    for k, ll in enumerate(lanelet_map.laneletLayer):
        for bound in (ll.leftBound, ll.rightBound):
            ax.plot([p.x for p in bound], [p.y for p in bound], color="#8a8f99", lw=0.6)
        c = ll.centerline
        ax.plot([p.x for p in c], [p.y for p in c], color=colours(k % 10), lw=1.4)
        for nxt in graph.following(ll):
            start = nxt.centerline[0]
            ax.plot([start.x], [start.y], "o", color="white", ms=2.5)
    ax.set_xlim(-25, 25)
    ax.set_ylim(1, 50)
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])
    ax.text(-24, 48, f"lanelet2: {len(lanelet_map.laneletLayer)} lanelets", color="white", fontsize=8)
    fig.savefig(out)


if __name__ == "__main__":
    if len(sys.argv) != 5:
        sys.exit(__doc__)
    main(sys.argv[1], float(sys.argv[2]), float(sys.argv[3]), sys.argv[4])
