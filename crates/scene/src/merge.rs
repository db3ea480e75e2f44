//! Junction merging for display and map export (the paper's supplementary material,
//! docs/protocol.md §2).

use crate::types::{Centerline, LaneGraph};

/// Disjoint sets over `0..n` with path halving and union by size.
struct UnionFind {
    parent: Vec<usize>,
    size: Vec<usize>,
}

impl UnionFind {
    fn new(n: usize) -> Self {
        UnionFind {
            parent: (0..n).collect(),
            size: vec![1; n],
        }
    }

    fn find(&mut self, mut x: usize) -> usize {
        while self.parent[x] != x {
            self.parent[x] = self.parent[self.parent[x]];
            x = self.parent[x];
        }
        x
    }

    fn union(&mut self, a: usize, b: usize) {
        let (mut a, mut b) = (self.find(a), self.find(b));
        if a == b {
            return;
        }
        if self.size[a] < self.size[b] {
            std::mem::swap(&mut a, &mut b);
        }
        self.parent[b] = a;
        self.size[a] += self.size[b];
    }
}

/// The junctions of the lane graph (see [`merge_junctions`] for which ends join): entry
/// `2 i` is the junction of the start of lane `i`, entry `2 i + 1` that of its end, `None`
/// for an end in no junction. Junctions are numbered `0..` in the order of their first end.
pub fn junctions(graph: &LaneGraph, threshold: f64) -> Vec<Option<usize>> {
    let n = graph.len();
    let assoc = graph.association_or_edges();
    // Node 2i is the start of lane i, node 2i + 1 its end.
    let usable = |i: usize| graph.lanes[i].points.len() >= 2;
    let mut uf = UnionFind::new(2 * n);
    let mut joined = vec![false; 2 * n];
    for i in 0..n {
        for j in 0..n {
            if i == j || !usable(i) || !usable(j) {
                continue;
            }
            if assoc.get(i * n + j).is_some_and(|&p| p > threshold) {
                uf.union(2 * i + 1, 2 * j);
                joined[2 * i + 1] = true;
                joined[2 * j] = true;
            }
        }
    }
    let mut id = vec![None; 2 * n];
    let mut out = vec![None; 2 * n];
    let mut count = 0;
    for node in 0..2 * n {
        if joined[node] {
            let r = uf.find(node);
            let j = *id[r].get_or_insert_with(|| {
                count += 1;
                count - 1
            });
            out[node] = Some(j);
        }
    }
    out
}

/// Merges the lane graph's junctions for display: returns the lanes with their end
/// points moved onto junction centres, in the same order, with the same scores.
///
/// The edges are the ordered pairs `(i, j)`, `i != j`, whose
/// [`LaneGraph::association_or_edges`] entry is above `threshold` (the paper uses 0.5).
/// An edge joins the end point of lane `i` and the start point of lane `j` into one
/// junction; junctions are the connected components of these end and start points
/// ([`junctions`]), so a split (one lane into two), a merge (two into one) and any mix of
/// them form one junction each. Every start or end point in a junction is replaced by the
/// mean of the junction's points (each lane end counted once); interior control points do
/// not move, and end points in no junction stay where they are.
///
/// This is for pictures and exported maps (crate `maps`): the metrics use the unmerged
/// curves. Lanes with fewer than
/// two control points take no part and are returned unchanged.
pub fn merge_junctions(graph: &LaneGraph, threshold: f64) -> Vec<Centerline> {
    let ids = junctions(graph, threshold);
    let end = |node: usize| {
        let pts = &graph.lanes[node / 2].points;
        let k = if node.is_multiple_of(2) {
            0
        } else {
            pts.len() - 1
        };
        (node / 2, k)
    };
    let count = ids.iter().flatten().max().map_or(0, |&m| m + 1);
    let mut sum = vec![[0.0f64; 2]; count];
    let mut members = vec![0usize; count];
    for (node, j) in ids.iter().enumerate() {
        if let Some(j) = *j {
            let (lane, k) = end(node);
            let p = graph.lanes[lane].points[k];
            sum[j][0] += p[0];
            sum[j][1] += p[1];
            members[j] += 1;
        }
    }
    let mut out = graph.lanes.clone();
    for (node, j) in ids.iter().enumerate() {
        if let Some(j) = *j {
            let c = members[j] as f64;
            let (lane, k) = end(node);
            out[lane].points[k] = [sum[j][0] / c, sum[j][1] / c];
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn lane(points: &[[f64; 2]]) -> Centerline {
        Centerline {
            points: points.to_vec(),
            score: Some(0.9),
        }
    }

    fn graph(lanes: Vec<Centerline>, edges: Vec<[usize; 2]>) -> LaneGraph {
        LaneGraph {
            lanes,
            edges,
            association: None,
        }
    }

    #[test]
    fn no_edges_changes_nothing() {
        let g = graph(
            vec![
                lane(&[[0.0, 0.0], [0.0, 5.0], [0.0, 10.0]]),
                lane(&[[3.0, 0.0], [3.0, 10.0]]),
            ],
            vec![],
        );
        assert_eq!(merge_junctions(&g, 0.5), g.lanes);
        assert!(merge_junctions(&LaneGraph::default(), 0.5).is_empty());
    }

    #[test]
    fn split_one_into_two() {
        // 0 ends at (0, 10); 1 starts at (1, 11), 2 starts at (-1, 12).
        let g = graph(
            vec![
                lane(&[[0.0, 0.0], [0.0, 5.0], [0.0, 10.0]]),
                lane(&[[1.0, 11.0], [2.0, 15.0], [3.0, 20.0]]),
                lane(&[[-1.0, 12.0], [-2.0, 15.0], [-3.0, 20.0]]),
            ],
            vec![[0, 1], [0, 2]],
        );
        let m = merge_junctions(&g, 0.5);
        let c = [0.0, 11.0];
        assert_eq!(m[0].points, vec![[0.0, 0.0], [0.0, 5.0], c]);
        assert_eq!(m[1].points, vec![c, [2.0, 15.0], [3.0, 20.0]]);
        assert_eq!(m[2].points, vec![c, [-2.0, 15.0], [-3.0, 20.0]]);
        assert!(m.iter().all(|l| l.score == Some(0.9)));
    }

    #[test]
    fn merge_two_into_one() {
        let g = graph(
            vec![
                lane(&[[-2.0, 0.0], [-1.0, 9.0]]),
                lane(&[[2.0, 0.0], [1.0, 9.0]]),
                lane(&[[0.0, 12.0], [0.0, 20.0]]),
            ],
            vec![[0, 2], [1, 2]],
        );
        let m = merge_junctions(&g, 0.5);
        let c = [0.0, 10.0];
        assert_eq!(m[0].points, vec![[-2.0, 0.0], c]);
        assert_eq!(m[1].points, vec![[2.0, 0.0], c]);
        assert_eq!(m[2].points, vec![c, [0.0, 20.0]]);
    }

    #[test]
    fn chain_makes_two_junctions() {
        let g = graph(
            vec![
                lane(&[[0.0, 0.0], [0.0, 10.0]]),
                lane(&[[0.0, 12.0], [0.0, 20.0]]),
                lane(&[[0.0, 24.0], [0.0, 30.0]]),
            ],
            vec![[0, 1], [1, 2]],
        );
        let m = merge_junctions(&g, 0.5);
        assert_eq!(m[0].points, vec![[0.0, 0.0], [0.0, 11.0]]);
        assert_eq!(m[1].points, vec![[0.0, 11.0], [0.0, 22.0]]);
        assert_eq!(m[2].points, vec![[0.0, 22.0], [0.0, 30.0]]);
    }

    #[test]
    fn association_threshold_and_diagonal() {
        let mut g = graph(
            vec![
                lane(&[[0.0, 0.0], [0.0, 10.0]]),
                lane(&[[0.0, 12.0], [0.0, 20.0]]),
            ],
            vec![],
        );
        // Strong self-association is ignored; 0 -> 1 at exactly the threshold is not an edge.
        g.association = Some(vec![0.9, 0.5, 0.1, 0.9]);
        assert_eq!(merge_junctions(&g, 0.5), g.lanes);
        g.association = Some(vec![0.9, 0.51, 0.1, 0.9]);
        let m = merge_junctions(&g, 0.5);
        assert_eq!(m[0].points[1], [0.0, 11.0]);
        assert_eq!(m[1].points[0], [0.0, 11.0]);
        // Edges are not consulted when an association is present.
        g.association = Some(vec![0.0; 4]);
        g.edges = vec![[0, 1]];
        assert_eq!(merge_junctions(&g, 0.5), g.lanes);
    }

    #[test]
    fn junction_shared_through_a_common_successor() {
        // 0 -> 2, 1 -> 2, 1 -> 3: ends of 0 and 1 and starts of 2 and 3 form one junction.
        let g = graph(
            vec![
                lane(&[[0.0, 0.0], [0.0, 8.0]]),
                lane(&[[4.0, 0.0], [4.0, 8.0]]),
                lane(&[[0.0, 12.0], [0.0, 20.0]]),
                lane(&[[4.0, 12.0], [4.0, 20.0]]),
            ],
            vec![[0, 2], [1, 2], [1, 3]],
        );
        let m = merge_junctions(&g, 0.5);
        let c = [2.0, 10.0];
        assert_eq!(m[0].points[1], c);
        assert_eq!(m[1].points[1], c);
        assert_eq!(m[2].points[0], c);
        assert_eq!(m[3].points[0], c);
    }

    #[test]
    fn degenerate_lanes_are_left_alone() {
        let g = graph(
            vec![
                lane(&[[0.0, 0.0]]),
                lane(&[[0.0, 12.0], [0.0, 20.0]]),
                lane(&[]),
            ],
            vec![[0, 1], [2, 1], [1, 2]],
        );
        assert_eq!(merge_junctions(&g, 0.5), g.lanes);
    }
}
