//! What is painted on the ground, as [`Prim`]s: the world's markings and the curbs found
//! where sidewalk meets asphalt.

use geom::Point;

use super::index::{GroundIndex, Pattern, Prim};
use super::look::Look;
use crate::world::{MarkingStyle, SurfaceKind, World};

/// Half the gap between the two lines of a double solid line (metres).
const DOUBLE_HALF_GAP: f64 = 0.075;
/// Crosswalk stripes: painted width and period across the road (metres).
const ZEBRA_STRIPE: f64 = 0.5;
const ZEBRA_PERIOD: f64 = 1.0;
/// Curb top (on the sidewalk side) and curb face / gutter (on the asphalt side), metres.
const CURB_TOP: f64 = 0.16;
const CURB_FACE: f64 = 0.12;

/// The world's markings as paint primitives, one group per marking.
pub(super) fn marking_prims(world: &World, look: &Look) -> Vec<Prim> {
    let mut prims = Vec::new();
    for (mi, m) in world.markings.iter().enumerate() {
        let w = m.width.max(0.01);
        let colour = if m.yellow { look.yellow } else { look.white };
        let (bands, nbands) = match m.style {
            MarkingStyle::DoubleSolid => (
                [
                    [-DOUBLE_HALF_GAP - w, -DOUBLE_HALF_GAP],
                    [DOUBLE_HALF_GAP, DOUBLE_HALF_GAP + w],
                ],
                2,
            ),
            _ => ([[-0.5 * w, 0.5 * w], [0.0, 0.0]], 1),
        };
        let pattern = match m.style {
            MarkingStyle::Dashed => {
                let period = look.dash_length + look.dash_gap;
                Some(Pattern {
                    period,
                    duty: look.dash_length,
                    phase: period * unit_hash(look.dash_seed, mi as u64),
                })
            }
            MarkingStyle::Crosswalk => Some(Pattern {
                period: ZEBRA_PERIOD,
                duty: ZEBRA_STRIPE,
                phase: 0.25,
            }),
            _ => None,
        };
        let reach = bands[..nbands]
            .iter()
            .map(|b| b[0].abs().max(b[1].abs()))
            .fold(0.0, f64::max);
        let mut s0 = 0.0;
        for (a, b) in simplify(&m.polyline) {
            let Some((dir, len)) = direction(a, b) else {
                continue;
            };
            prims.push(Prim {
                a,
                dir,
                len,
                s0,
                bands,
                nbands,
                pattern,
                colour,
                alpha: look.paint_alpha,
                group: mi as u32,
                reach,
            });
            s0 += len;
        }
    }
    prims
}

/// Curbs along every boundary between sidewalk and asphalt (as drawn, after overlaps):
/// the edges of sidewalk and asphalt polygons are probed every metre on both sides.
/// Groups are numbered from `first_group`.
pub(super) fn curb_prims(
    world: &World,
    index: &GroundIndex,
    look: &Look,
    first_group: u32,
) -> Vec<Prim> {
    // Runs of curb: (start, end) with the sidewalk on the left, and the group they join.
    let mut runs: Vec<(Point, Point, u32)> = Vec::new();
    let mut group = first_group;
    for s in &world.surfaces {
        if !matches!(s.kind, SurfaceKind::Sidewalk | SurfaceKind::Asphalt) {
            continue;
        }
        let poly = &s.polygon;
        let n = poly.len();
        if n < 3 {
            continue;
        }
        let mut last_end: Option<Point> = None;
        for i in 0..n {
            let (a, b) = (poly[i], poly[(i + 1) % n]);
            let Some((dir, len)) = direction(a, b) else {
                continue;
            };
            let left = [-dir[1], dir[0]];
            let pieces = (len.ceil() as usize).clamp(1, 100_000);
            // Sidewalk side per piece: +1 left, -1 right, 0 no curb.
            let side_of = |k: usize| {
                let t = (k as f64 + 0.5) / pieces as f64 * len;
                let m = [a[0] + t * dir[0], a[1] + t * dir[1]];
                let probe = 0.06;
                let l = index.surface([m[0] + probe * left[0], m[1] + probe * left[1]]);
                let r = index.surface([m[0] - probe * left[0], m[1] - probe * left[1]]);
                match (l, r) {
                    (SurfaceKind::Sidewalk, SurfaceKind::Asphalt) => 1,
                    (SurfaceKind::Asphalt, SurfaceKind::Sidewalk) => -1,
                    _ => 0,
                }
            };
            let mut k = 0;
            while k < pieces {
                let side = side_of(k);
                if side == 0 {
                    k += 1;
                    last_end = None;
                    continue;
                }
                let start = k;
                while k < pieces && side_of(k) == side {
                    k += 1;
                }
                let t0 = start as f64 / pieces as f64 * len;
                let t1 = k as f64 / pieces as f64 * len;
                let p = [a[0] + t0 * dir[0], a[1] + t0 * dir[1]];
                let q = [a[0] + t1 * dir[0], a[1] + t1 * dir[1]];
                // Continue the previous run's group when this run starts where it ended.
                let continues = last_end.is_some_and(|e| (e[0] - p[0]).hypot(e[1] - p[1]) < 1e-6);
                if !continues {
                    group += 1;
                }
                last_end = if k == pieces { Some(q) } else { None };
                if side > 0 {
                    runs.push((p, q, group));
                } else {
                    runs.push((q, p, group));
                }
            }
        }
    }
    let mut prims = Vec::with_capacity(2 * runs.len());
    let ngroups = group + 1 - first_group;
    for (band, colour, offset) in [
        ([0.0, CURB_TOP], look.curb_top, 0),
        ([-CURB_FACE, 0.0], look.curb_face, ngroups),
    ] {
        for &(p, q, g) in &runs {
            let Some((dir, len)) = direction(p, q) else {
                continue;
            };
            prims.push(Prim {
                a: p,
                dir,
                len,
                s0: 0.0,
                bands: [band, [0.0, 0.0]],
                nbands: 1,
                pattern: None,
                colour,
                alpha: 1.0,
                group: g + offset,
                reach: CURB_TOP.max(CURB_FACE),
            });
        }
    }
    prims
}

/// Tolerance of [`simplify`] (metres).
const SIMPLIFY_TOLERANCE: f64 = 0.01;
/// The most input points one simplified segment spans.
const SIMPLIFY_SPAN: usize = 64;

/// The polyline as fewer straight pieces: consecutive points are merged into one segment
/// while every point in between stays within [`SIMPLIFY_TOLERANCE`] of it (a straight line
/// sampled every 0.5 m becomes one segment per 32 m), which cuts the primitives each
/// pixel tests.
fn simplify(line: &[Point]) -> Vec<(Point, Point)> {
    let mut out = Vec::new();
    let mut i = 0;
    while i + 1 < line.len() {
        let a = line[i];
        let mut j = i + 1;
        while j + 1 < line.len() && j + 1 - i <= SIMPLIFY_SPAN {
            let b = line[j + 1];
            let Some((dir, _)) = direction(a, b) else {
                break;
            };
            let straight = line[i + 1..=j].iter().all(|p| {
                let d = (p[0] - a[0]) * dir[1] - (p[1] - a[1]) * dir[0];
                d.abs() <= SIMPLIFY_TOLERANCE
            });
            if !straight {
                break;
            }
            j += 1;
        }
        out.push((a, line[j]));
        i = j;
    }
    out
}

fn direction(a: Point, b: Point) -> Option<(Point, f64)> {
    let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
    let len = dx.hypot(dy);
    (len > 1e-9 && len.is_finite()).then(|| ([dx / len, dy / len], len))
}

/// A hash of `(seed, k)` in [0, 1).
pub(super) fn unit_hash(seed: u64, k: u64) -> f64 {
    let mut z = seed ^ k.wrapping_mul(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^= z >> 31;
    (z >> 11) as f64 / (1u64 << 53) as f64
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn simplify_merges_straight_runs_and_keeps_corners() {
        let mut line: Vec<Point> = (0..=10).map(|k| [f64::from(k) * 0.5, 0.0]).collect();
        line.extend((1..=4).map(|k| [5.0, f64::from(k) * 0.5]));
        let s = simplify(&line);
        assert_eq!(s, vec![([0.0, 0.0], [5.0, 0.0]), ([5.0, 0.0], [5.0, 2.0])]);
        // A gentle curve stays within the tolerance of its chords.
        let arc: Vec<Point> = (0..200)
            .map(|k| {
                let t = f64::from(k) * 0.5 / 50.0;
                [50.0 * t.sin(), 50.0 * (1.0 - t.cos())]
            })
            .collect();
        let s = simplify(&arc);
        assert!(s.len() < 199 && s.len() > 10, "{}", s.len());
        assert_eq!(s[0].0, arc[0]);
        assert_eq!(s[s.len() - 1].1, arc[199]);
    }
}
