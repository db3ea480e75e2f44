//! `bevgraph export-map`: scenes (predictions or ground truth) as map files for planners and
//! map tools: Lanelet2 OSM XML, OpenDRIVE or GeoJSON, one file per scene (crate `maps`).

use std::collections::HashSet;
use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::{Args, ValueEnum};
use dataset::{Dataset, GlobalPose};
use maps::MapOptions;
use scene::{ClassList, ReadOptions, Scene};

use crate::viz_cmd::file_stem;

pub const EXAMPLES: &str = "\
Examples:
  bevgraph export-map --scenes pred.jsonl --format lanelet2 --out maps/
  bevgraph export-map --scenes pred.jsonl --format opendrive --out maps/
  bevgraph export-map --scenes data/synth-val --split val --format geojson --out maps-gt/
  bevgraph export-map --scenes pred.jsonl --token synth-00000007-000012 --format lanelet2 \\
      --origin 48.137,11.575 --lane-width 3.2 --out maps/
  bevgraph export-map --scenes data/nuscenes-val --global --format geojson --out maps-city/
  bevgraph export-map --scenes pred.jsonl --global --poses data/nuscenes-val \\
      --format lanelet2 --out maps-city/

Each scene becomes OUT/<token>.osm (Lanelet2), OUT/<token>.xodr (OpenDRIVE) or
OUT/<token>.geojson. The map is in the
camera's bird's-eye-view frame: BEV x is the map's local x (east), BEV z its local y
(north), metres, placed on the globe by the local tangent plane at --origin (latitude and
longitude; load a Lanelet2 file with lanelet2.io.load(path,
lanelet2.projection.LocalCartesianProjector(lanelet2.io.Origin(lat, lon))) at the same
origin). With --global the map is in the dataset's global frame instead (nuScenes' log map,
an Argoverse 2 city; X east, Y north), through each sample's recorded pose (`global` in
samples.jsonl, written by `prepare nuscenes` and `prepare av2`; predictions take them from
--poses, the dataset they were predicted on); --origin then defaults to the map's own
origin for the four nuScenes maps (the devkit's), else give it. Predicted lanes and objects scoring at most --min-score are left out; lanes joined
by a successor edge meet in one point and one direction (the junction merged as in the
pictures); in Lanelet2 they share their boundary nodes there, so its routing graph has the
edge; in OpenDRIVE they link directly or through a direct junction with a connection per
edge.
Lanelet2 files hold the lanes (one lanelet per centerline, boundaries half a lane width
either side); OpenDRIVE files a road per centerline (the curve as an exact paramPoly3, one
driving lane of the lane width); GeoJSON files the lanes (LineStrings: id, score, successors) and the objects
(Polygons: class, score, heading in degrees from east). A scene without lanes gives an
empty map (a note says how many).";

/// The map formats.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum MapFormat {
    /// Lanelet2 (OSM XML): lanes as lanelets, successors through shared boundary nodes.
    Lanelet2,
    /// GeoJSON (RFC 7946): lanes as LineStrings, objects as Polygons.
    Geojson,
    /// OpenDRIVE 1.7: lanes as roads with one driving lane, successors as road links or
    /// direct junctions.
    Opendrive,
}

/// Arguments of `bevgraph export-map`.
#[derive(Debug, Args)]
pub struct ExportMapArgs {
    /// The scenes: a scene file (JSON Lines or JSON; predictions or ground truth) or a
    /// dataset directory (its ground truth; see --split).
    #[arg(long, value_name = "FILE|DIR")]
    pub scenes: PathBuf,
    /// With a dataset directory: the split to export (train, val, unassigned or all).
    #[arg(long, default_value = "all", value_parser = ["train", "val", "unassigned", "all"])]
    pub split: String,
    /// Export only the scenes with these tokens (repeat the option for more).
    #[arg(long, value_name = "TOKEN")]
    pub token: Vec<String>,
    /// The file format.
    #[arg(long, value_enum)]
    pub format: MapFormat,
    /// Output directory (created if missing); existing files of the same names are
    /// replaced.
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    /// Lane width in metres (the Lanelet2 boundaries are half of it either side).
    #[arg(long, default_value_t = 3.5, value_name = "METRES")]
    pub lane_width: f64,
    /// The latitude and longitude (degrees) of the map's local origin: the camera's (default
    /// 0,0), or with --global the global frame's (default: the nuScenes map's own).
    #[arg(long, value_name = "LAT,LON", value_parser = parse_origin)]
    pub origin: Option<[f64; 2]>,
    /// Leave out predicted lanes and objects scoring at most this (0.3: the evaluation's
    /// lane threshold).
    #[arg(long, default_value_t = 0.3, value_name = "SCORE")]
    pub min_score: f64,
    /// Write the maps in the dataset's global frame (nuScenes' log map, an Argoverse 2
    /// city) through each sample's recorded pose, instead of the camera's BEV frame.
    #[arg(long)]
    pub global: bool,
    /// With --global and a scene file: the dataset directory whose samples give the poses
    /// (by token; the dataset the scenes were predicted on).
    #[arg(long, value_name = "DIR", requires = "global")]
    pub poses: Option<PathBuf>,
}

/// The latitude and longitude of the origins of nuScenes' four maps (the devkit's
/// georeference, nuscenes-devkit issue 144): where `--global` maps of them are placed
/// unless `--origin` is given.
const NUSCENES_MAP_ORIGINS: [(&str, [f64; 2]); 4] = [
    ("boston-seaport", [42.336849169438615, -71.05785369873047]),
    (
        "singapore-onenorth",
        [1.2882100868743724, 103.78475189208984],
    ),
    (
        "singapore-hollandvillage",
        [1.2993652317780957, 103.78217697143555],
    ),
    (
        "singapore-queenstown",
        [1.2782562240223188, 103.76741409301758],
    ),
];

/// The global pose of every sample of the dataset in `dir`, by token.
fn poses_of(
    dir: &std::path::Path,
) -> Result<std::collections::HashMap<String, Option<GlobalPose>>> {
    let ds =
        Dataset::open(dir).with_context(|| format!("opening the dataset {}", dir.display()))?;
    Ok(ds
        .samples
        .into_iter()
        .map(|r| (r.token, r.global))
        .collect())
}

fn parse_origin(s: &str) -> Result<[f64; 2], String> {
    let parts: Vec<&str> = s.split(',').map(str::trim).collect();
    let [lat, lon] = parts[..] else {
        return Err(format!("expected LAT,LON in degrees, got {s:?}"));
    };
    let num = |v: &str, what: &str, limit: f64| {
        v.parse::<f64>()
            .ok()
            .filter(|x| x.is_finite() && x.abs() <= limit)
            .ok_or_else(|| {
                format!("{what} {v:?} is not a number of degrees in [-{limit}, {limit}]")
            })
    };
    Ok([num(lat, "latitude", 90.0)?, num(lon, "longitude", 180.0)?])
}

/// The scenes of a scene file or of a dataset's split.
fn read(a: &ExportMapArgs) -> Result<Vec<Scene>> {
    if a.scenes.is_dir() {
        let ds = Dataset::open(&a.scenes)
            .with_context(|| format!("opening the dataset {}", a.scenes.display()))?;
        return Ok(ds
            .samples
            .iter()
            .filter(|r| a.split == "all" || r.split.name() == a.split)
            .map(|r| r.scene.clone())
            .collect());
    }
    // The reference code's eight nuScenes classes include the paper's six.
    let read = scene::read_scenes(
        &a.scenes,
        &ReadOptions::prediction(&ClassList::nuscenes_reference()),
    )
    .with_context(|| format!("reading the scenes {}", a.scenes.display()))?;
    for w in &read.warnings {
        eprintln!("warning: {w}");
    }
    Ok(read.scenes)
}

pub fn run(a: &ExportMapArgs) -> Result<()> {
    if !(a.lane_width.is_finite() && a.lane_width > 0.0) {
        bail!(
            "--lane-width must be a positive number of metres, got {}",
            a.lane_width
        );
    }
    let mut scenes = read(a)?;
    if !a.token.is_empty() {
        let wanted: HashSet<&str> = a.token.iter().map(String::as_str).collect();
        let found: HashSet<&str> = scenes.iter().map(|s| s.token.as_str()).collect();
        if let Some(missing) = a.token.iter().find(|t| !found.contains(t.as_str())) {
            bail!("{}: no scene has the token {missing:?}", a.scenes.display());
        }
        scenes.retain(|s| wanted.contains(s.token.as_str()));
    }
    let base = MapOptions {
        lane_width: a.lane_width,
        origin: a.origin.unwrap_or([0.0, 0.0]),
        min_score: a.min_score,
        ..MapOptions::default()
    };
    // Per scene: the scene to write (moved onto its map with --global) and its options.
    let mut placed: Vec<(Scene, MapOptions)> = Vec::with_capacity(scenes.len());
    if a.global {
        let poses_dir = match (&a.poses, a.scenes.is_dir()) {
            (Some(d), _) => d.clone(),
            (None, true) => a.scenes.clone(),
            (None, false) => bail!(
                "--global with a scene file needs the poses: --poses DATASET_DIR (the dataset {} was predicted on)",
                a.scenes.display()
            ),
        };
        let poses = poses_of(&poses_dir)?;
        let samples = poses_dir.join(dataset::SAMPLES_FILE);
        let mut unplaced_maps = std::collections::BTreeSet::new();
        for s in scenes {
            let pose = match poses.get(&s.token) {
                None => bail!(
                    "{}: no sample has the token {:?} (--global takes each scene's pose from the dataset it was predicted on)",
                    samples.display(),
                    s.token
                ),
                Some(None) => bail!(
                    "{}: sample {:?} has no global pose (`global`: a synthetic sample, or one prepared by a bevgraph older than the field: prepare it again)",
                    samples.display(),
                    s.token
                ),
                Some(Some(p)) => p,
            };
            let known = NUSCENES_MAP_ORIGINS.iter().find(|(m, _)| *m == pose.map);
            let origin = match (a.origin, known) {
                (Some(o), _) => o,
                (None, Some((_, o))) => *o,
                (None, None) => {
                    unplaced_maps.insert(pose.map.clone());
                    [0.0, 0.0]
                }
            };
            placed.push((
                maps::scene_on_map(&s, &pose.bev_to_map),
                MapOptions { origin, ..base },
            ));
        }
        if !unplaced_maps.is_empty() {
            eprintln!(
                "note: no known latitude and longitude for the origin of {}: placed at 0,0 (give --origin LAT,LON)",
                unplaced_maps.into_iter().collect::<Vec<_>>().join(", ")
            );
        }
    } else {
        placed.extend(scenes.into_iter().map(|s| (s, base)));
    }
    std::fs::create_dir_all(&a.out)
        .with_context(|| format!("{}: cannot create the output directory", a.out.display()))?;
    let ext = match a.format {
        MapFormat::Lanelet2 => "osm",
        MapFormat::Geojson => "geojson",
        MapFormat::Opendrive => "xodr",
    };
    let mut names = HashSet::new();
    let mut empty = 0usize;
    for (k, (s, opts)) in placed.iter().enumerate() {
        let mut name = file_stem(&s.token);
        if !names.insert(name.clone()) {
            name = format!("{name}-{k}");
            names.insert(name.clone());
        }
        if maps::LaneMap::new(s, opts).lanes.is_empty() {
            empty += 1;
        }
        let text = match a.format {
            MapFormat::Lanelet2 => maps::lanelet2::to_osm(s, opts),
            MapFormat::Opendrive => maps::opendrive::to_xodr(s, opts),
            MapFormat::Geojson => {
                let mut t = serde_json::to_string_pretty(&maps::geojson::to_geojson(s, opts))?;
                t.push('\n');
                t
            }
        };
        let path = a.out.join(format!("{name}.{ext}"));
        scene::write_bytes_atomic(&path, text.as_bytes())
            .with_context(|| format!("{}: cannot write the map", path.display()))?;
    }
    crate::outln!(
        "wrote {} {} map{} to {}{}",
        placed.len(),
        ext,
        if placed.len() == 1 { "" } else { "s" },
        a.out.display(),
        if a.global {
            " (the dataset's global frame)"
        } else {
            ""
        }
    );
    if empty > 0 {
        eprintln!(
            "note: {empty} of {} scenes have no lane above --min-score {}: their maps have no lanes",
            placed.len(),
            a.min_score
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::parse_origin;

    #[test]
    fn origins_parse_or_say_why_not() {
        assert_eq!(parse_origin("48.137, 11.575"), Ok([48.137, 11.575]));
        assert!(
            parse_origin("48.1")
                .expect_err("refused")
                .contains("LAT,LON")
        );
        assert!(
            parse_origin("91,0")
                .expect_err("refused")
                .contains("latitude")
        );
        assert!(
            parse_origin("0,x")
                .expect_err("refused")
                .contains("longitude")
        );
    }
}
