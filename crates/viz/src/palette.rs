//! The colours of every picture, in one place.
//!
//! Start and end points follow the paper's figures: a green dot where a centerline starts,
//! a red dot where it ends (traffic flows from green to red). Lane colours avoid pure greens
//! and reds so that the dots stay readable.

/// An sRGB colour without alpha.
pub type Rgb = [u8; 3];

/// The background of a BEV picture (outside the visibility mask).
pub const BACKGROUND: Rgb = [18, 20, 26];
/// The visible part of the ROI (the visibility mask), lighter than the background.
pub const VISIBLE: Rgb = [44, 50, 62];
/// The strip below the ROI's near edge (between the camera and `z_min`).
pub const BELOW_ROI: Rgb = [10, 11, 14];
/// The 10 m grid lines (drawn with [`GRID_ALPHA`]).
pub const GRID: Rgb = [255, 255, 255];
/// Opacity of the grid lines.
pub const GRID_ALPHA: u8 = 30;
/// Grid labels.
pub const LABEL: Rgb = [150, 154, 166];
/// The start point of a centerline.
pub const START: Rgb = [40, 220, 60];
/// The end point of a centerline.
pub const END: Rgb = [235, 40, 40];
/// A successor edge drawn between an end and a start that do not coincide.
pub const EDGE: Rgb = [255, 214, 0];
/// The ego camera and its field-of-view rays.
pub const EGO: Rgb = [235, 235, 235];
/// The background behind composed panels.
pub const PANEL_BACKGROUND: Rgb = [12, 12, 16];

/// Distinct lane colours; lane `i` gets `LANES[i % LANES.len()]`.
pub const LANES: [Rgb; 12] = [
    [86, 180, 233],  // sky blue
    [230, 159, 0],   // orange
    [204, 121, 167], // pink
    [160, 130, 255], // violet
    [240, 228, 66],  // yellow
    [0, 190, 200],   // teal
    [225, 225, 225], // light grey
    [255, 150, 90],  // apricot
    [70, 110, 255],  // royal blue
    [230, 70, 255],  // magenta
    [190, 170, 90],  // khaki
    [255, 200, 220], // blush
];

/// The colour of lane `index` in the per-lane palette.
pub fn lane(index: usize) -> Rgb {
    LANES[index % LANES.len()]
}

/// The colour of an object class: fixed colours for the nuScenes / paper classes, and a
/// stable colour derived from the name for any other class.
pub fn class(name: &str) -> Rgb {
    match name {
        "car" => [66, 135, 245],
        "truck" => [255, 140, 0],
        "bus" => [255, 215, 0],
        "trailer" => [180, 120, 70],
        "construction_vehicle" => [210, 180, 100],
        "pedestrian" => [255, 80, 200],
        "motorcycle" => [0, 225, 225],
        "bicycle" => [170, 255, 100],
        other => {
            // FNV-1a: the same name gets the same colour on every run and machine.
            let hash = other.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| {
                (h ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01b3)
            });
            let [r, g, b] = LANES[(hash % LANES.len() as u64) as usize];
            [
                r.saturating_add(20),
                g.saturating_add(20),
                b.saturating_add(20),
            ]
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn classes_are_distinct_and_stable() {
        let names = ["car", "truck", "bus", "pedestrian", "motorcycle", "bicycle"];
        for (i, a) in names.iter().enumerate() {
            for b in &names[i + 1..] {
                assert_ne!(class(a), class(b), "{a} / {b}");
            }
        }
        assert_eq!(class("tram"), class("tram"));
        assert_eq!(lane(0), lane(LANES.len()));
    }
}
