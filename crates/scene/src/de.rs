//! Hand-written serde visitors for one scene: one pass over the JSON text, no
//! intermediate `serde_json::Value`, field paths tracked for errors, unknown fields
//! rejected (ground truth) or recorded (predictions).
//!
//! Paths are built on the way out of an error: each level that sees a child fail pushes
//! its own segment, so the success path costs nothing.

use std::fmt;

use serde::de::{self, DeserializeSeed, Error as _, IgnoredAny, MapAccess, SeqAccess, Visitor};

use crate::read::SceneKind;
use crate::semantic::SemanticRef;
use crate::types::{Centerline, LaneGraph, Object, Scene};

/// The most centerlines a scene may hold. A road scene in the 50 m region of interest has
/// well under a hundred, the network at most 1000 queries; the cap keeps what one scene
/// costs bounded: its `N x N` association (10^6 entries, 8 MB) and the evaluation's
/// pairwise work. A file asking for more is refused while it is read, before the lanes or
/// the association are stored.
pub const MAX_LANES: usize = 1000;

/// Called before element `k` of a list is read: at [`MAX_LANES`], refuses the list when it
/// has one more element (the caller names the field), without storing it.
fn refuse_past_cap<'de, A: SeqAccess<'de>>(
    seq: &mut A,
    k: usize,
    what: &str,
) -> Result<(), A::Error> {
    if k == MAX_LANES && seq.next_element::<IgnoredAny>()?.is_some() {
        return Err(de::Error::custom(format!(
            "a scene holds at most {MAX_LANES} {what}, this one has more (scene::MAX_LANES: the association of N centerlines has N x N entries)"
        )));
    }
    Ok(())
}

/// One segment of a field path.
#[derive(Clone, Debug)]
pub(crate) enum Seg {
    Key(&'static str),
    Name(String),
    Index(usize),
}

/// Formats segments (outermost first) as `lanes[2].points[1][0]`.
pub(crate) fn path_string(segs: impl IntoIterator<Item = Seg>) -> String {
    let mut out = String::new();
    for s in segs {
        match s {
            Seg::Key(k) => push_key(&mut out, k),
            Seg::Name(k) => push_key(&mut out, &k),
            Seg::Index(i) => {
                out.push('[');
                out.push_str(&i.to_string());
                out.push(']');
            }
        }
    }
    out
}

fn push_key(out: &mut String, k: &str) {
    if !out.is_empty() {
        out.push('.');
    }
    out.push_str(k);
}

/// Where an unknown field sits: its path with indices and without (the grouping key).
#[derive(Clone, Debug)]
pub(crate) struct UnknownField {
    pub path: String,
    pub key: String,
    pub known: &'static str,
}

/// Parsing state of one scene.
pub(crate) struct Ctx {
    pub kind: SceneKind,
    /// Path of the first error, innermost segment first.
    pub err_path: Vec<Seg>,
    /// Unknown fields met (predictions only; in ground truth they are errors).
    pub unknown: Vec<UnknownField>,
    /// Length of each association row, to check the shape against the lane count.
    pub assoc_rows: Vec<usize>,
}

impl Ctx {
    pub fn new(kind: SceneKind) -> Self {
        Ctx {
            kind,
            err_path: Vec::new(),
            unknown: Vec::new(),
            assoc_rows: Vec::new(),
        }
    }

    /// The error path, outermost first.
    pub fn take_path(&mut self) -> String {
        path_string(self.err_path.drain(..).rev())
    }
}

/// Adds `seg` to the error path when `r` is an error.
#[inline(always)]
fn at<T, E>(ctx: &mut Ctx, seg: Seg, r: Result<T, E>) -> Result<T, E> {
    if r.is_err() {
        ctx.err_path.push(seg);
    }
    r
}

/// Where a map sits, for unknown-field paths.
#[derive(Clone, Copy)]
enum Level {
    Scene,
    Lane(usize),
    Object(usize),
    Semantic,
}

impl Level {
    fn paths(self, name: &str) -> (String, String) {
        match self {
            Level::Scene => (name.to_owned(), name.to_owned()),
            Level::Lane(i) => (format!("lanes[{i}].{name}"), format!("lanes[].{name}")),
            Level::Object(i) => (format!("objects[{i}].{name}"), format!("objects[].{name}")),
            Level::Semantic => (format!("semantic.{name}"), format!("semantic.{name}")),
        }
    }
}

/// Handles a key that is not a field of this kind: an error in ground truth, a recorded
/// warning (and the value skipped) in predictions.
fn unknown_field<'de, A: MapAccess<'de>>(
    ctx: &mut Ctx,
    map: &mut A,
    name: String,
    level: Level,
    known: &'static str,
) -> Result<(), A::Error> {
    if ctx.kind == SceneKind::GroundTruth {
        ctx.err_path.push(Seg::Name(name));
        return Err(A::Error::custom(format_args!(
            "unknown field in ground truth (expected one of: {known})"
        )));
    }
    let (path, key) = level.paths(&name);
    let r = map.next_value::<IgnoredAny>().map(|_| ());
    let r = at(ctx, Seg::Name(name), r);
    ctx.unknown.push(UnknownField { path, key, known });
    r
}

fn duplicate<E: de::Error>(ctx: &mut Ctx, key: &'static str) -> E {
    ctx.err_path.push(Seg::Key(key));
    E::custom("duplicate field (each field appears once)")
}

fn missing<E: de::Error>(ctx: &mut Ctx, key: &'static str, what: &str) -> E {
    ctx.err_path.push(Seg::Key(key));
    E::custom(format_args!("missing field ({what})"))
}

// ---------------------------------------------------------------------------------------
// Keys

/// A map key: the index of a known field, or an unknown name.
enum Key {
    Known(usize),
    Unknown(String),
}

struct KeySeed(&'static [&'static str]);

impl<'de> DeserializeSeed<'de> for KeySeed {
    type Value = Key;
    fn deserialize<D: de::Deserializer<'de>>(self, d: D) -> Result<Key, D::Error> {
        d.deserialize_str(self)
    }
}

impl<'de> Visitor<'de> for KeySeed {
    type Value = Key;
    fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("a field name")
    }
    fn visit_str<E: de::Error>(self, v: &str) -> Result<Key, E> {
        Ok(match self.0.iter().position(|k| *k == v) {
            Some(i) => Key::Known(i),
            None => Key::Unknown(v.to_owned()),
        })
    }
}

// ---------------------------------------------------------------------------------------
// Leaves

/// A JSON number as `f64`.
struct Number;

impl<'de> DeserializeSeed<'de> for Number {
    type Value = f64;
    fn deserialize<D: de::Deserializer<'de>>(self, d: D) -> Result<f64, D::Error> {
        d.deserialize_f64(self)
    }
}

impl<'de> Visitor<'de> for Number {
    type Value = f64;
    fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("a number")
    }
    fn visit_f64<E: de::Error>(self, v: f64) -> Result<f64, E> {
        Ok(v)
    }
    fn visit_u64<E: de::Error>(self, v: u64) -> Result<f64, E> {
        Ok(v as f64)
    }
    fn visit_i64<E: de::Error>(self, v: i64) -> Result<f64, E> {
        Ok(v as f64)
    }
}

/// An optional number (`null` = absent).
struct OptNumber;

impl<'de> DeserializeSeed<'de> for OptNumber {
    type Value = Option<f64>;
    fn deserialize<D: de::Deserializer<'de>>(self, d: D) -> Result<Option<f64>, D::Error> {
        d.deserialize_option(self)
    }
}

impl<'de> Visitor<'de> for OptNumber {
    type Value = Option<f64>;
    fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("a number or null")
    }
    fn visit_none<E: de::Error>(self) -> Result<Option<f64>, E> {
        Ok(None)
    }
    fn visit_unit<E: de::Error>(self) -> Result<Option<f64>, E> {
        Ok(None)
    }
    fn visit_some<D: de::Deserializer<'de>>(self, d: D) -> Result<Option<f64>, D::Error> {
        Number.deserialize(d).map(Some)
    }
}

/// A string.
struct Text(&'static str);

impl<'de> DeserializeSeed<'de> for Text {
    type Value = String;
    fn deserialize<D: de::Deserializer<'de>>(self, d: D) -> Result<String, D::Error> {
        d.deserialize_string(self)
    }
}

impl<'de> Visitor<'de> for Text {
    type Value = String;
    fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.0)
    }
    fn visit_str<E: de::Error>(self, v: &str) -> Result<String, E> {
        Ok(v.to_owned())
    }
    fn visit_string<E: de::Error>(self, v: String) -> Result<String, E> {
        Ok(v)
    }
}

/// An optional string (`null` = absent).
struct OptText(&'static str);

impl<'de> DeserializeSeed<'de> for OptText {
    type Value = Option<String>;
    fn deserialize<D: de::Deserializer<'de>>(self, d: D) -> Result<Option<String>, D::Error> {
        d.deserialize_option(self)
    }
}

impl<'de> Visitor<'de> for OptText {
    type Value = Option<String>;
    fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{} or null", self.0)
    }
    fn visit_none<E: de::Error>(self) -> Result<Option<String>, E> {
        Ok(None)
    }
    fn visit_unit<E: de::Error>(self) -> Result<Option<String>, E> {
        Ok(None)
    }
    fn visit_some<D: de::Deserializer<'de>>(self, d: D) -> Result<Option<String>, D::Error> {
        Text(self.0).deserialize(d).map(Some)
    }
}

fn numbers(n: usize) -> String {
    if n == 1 {
        "1 number".to_owned()
    } else {
        format!("{n} numbers")
    }
}

/// Counts and skips what is left of a sequence.
fn rest<'de, A: SeqAccess<'de>>(seq: &mut A) -> Result<usize, A::Error> {
    let mut k = 0;
    while seq.next_element::<IgnoredAny>()?.is_some() {
        k += 1;
    }
    Ok(k)
}

/// A point `[x, z]`.
struct Point<'c>(&'c mut Ctx);

impl<'de> DeserializeSeed<'de> for Point<'_> {
    type Value = [f64; 2];
    fn deserialize<D: de::Deserializer<'de>>(self, d: D) -> Result<[f64; 2], D::Error> {
        d.deserialize_seq(self)
    }
}

impl<'de> Visitor<'de> for Point<'_> {
    type Value = [f64; 2];
    fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("a point [x, z] (2 numbers, metres)")
    }
    fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<[f64; 2], A::Error> {
        let mut p = [0.0; 2];
        for (c, slot) in p.iter_mut().enumerate() {
            let r = seq.next_element_seed(Number);
            match at(self.0, Seg::Index(c), r)? {
                Some(x) => *slot = x,
                None => {
                    return Err(A::Error::custom(format_args!(
                        "expected a point [x, z] (2 numbers), found {}",
                        numbers(c)
                    )));
                }
            }
        }
        let extra = rest(&mut seq)?;
        if extra > 0 {
            return Err(A::Error::custom(format_args!(
                "expected a point [x, z] (2 numbers), found {}",
                numbers(2 + extra)
            )));
        }
        Ok(p)
    }
}

/// A list of points.
struct Points<'c>(&'c mut Ctx);

impl<'de> DeserializeSeed<'de> for Points<'_> {
    type Value = Vec<[f64; 2]>;
    fn deserialize<D: de::Deserializer<'de>>(self, d: D) -> Result<Self::Value, D::Error> {
        d.deserialize_seq(self)
    }
}

impl<'de> Visitor<'de> for Points<'_> {
    type Value = Vec<[f64; 2]>;
    fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("a list of control points [[x, z], ...]")
    }
    fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<Self::Value, A::Error> {
        let mut out = Vec::with_capacity(4);
        loop {
            let k = out.len();
            let r = seq.next_element_seed(Point(self.0));
            match at(self.0, Seg::Index(k), r)? {
                Some(p) => out.push(p),
                None => return Ok(out),
            }
        }
    }
}

/// A lane index.
struct LaneIndex;

const LANE_INDEX: &str = "a lane index (a non-negative integer)";

impl<'de> DeserializeSeed<'de> for LaneIndex {
    type Value = usize;
    fn deserialize<D: de::Deserializer<'de>>(self, d: D) -> Result<usize, D::Error> {
        d.deserialize_u64(self)
    }
}

impl<'de> Visitor<'de> for LaneIndex {
    type Value = usize;
    fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(LANE_INDEX)
    }
    fn visit_u64<E: de::Error>(self, v: u64) -> Result<usize, E> {
        usize::try_from(v).map_err(|_| E::custom(format_args!("expected {LANE_INDEX}, found {v}")))
    }
    fn visit_i64<E: de::Error>(self, v: i64) -> Result<usize, E> {
        usize::try_from(v).map_err(|_| E::custom(format_args!("expected {LANE_INDEX}, found {v}")))
    }
    fn visit_f64<E: de::Error>(self, v: f64) -> Result<usize, E> {
        Err(E::custom(format_args!(
            "expected {LANE_INDEX}, found {v:?}"
        )))
    }
}

/// An edge `[i, j]`.
struct Edge<'c>(&'c mut Ctx);

const EDGE: &str = "an edge [i, j] (2 lane indices)";

impl<'de> DeserializeSeed<'de> for Edge<'_> {
    type Value = [usize; 2];
    fn deserialize<D: de::Deserializer<'de>>(self, d: D) -> Result<[usize; 2], D::Error> {
        d.deserialize_seq(self)
    }
}

impl<'de> Visitor<'de> for Edge<'_> {
    type Value = [usize; 2];
    fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(EDGE)
    }
    fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<[usize; 2], A::Error> {
        let mut e = [0; 2];
        for (c, slot) in e.iter_mut().enumerate() {
            let r = seq.next_element_seed(LaneIndex);
            match at(self.0, Seg::Index(c), r)? {
                Some(x) => *slot = x,
                None => {
                    return Err(A::Error::custom(format_args!(
                        "expected {EDGE}, found {}",
                        numbers(c)
                    )));
                }
            }
        }
        let extra = rest(&mut seq)?;
        if extra > 0 {
            return Err(A::Error::custom(format_args!(
                "expected {EDGE}, found {}",
                numbers(2 + extra)
            )));
        }
        Ok(e)
    }
}

/// The list of edges.
struct Edges<'c>(&'c mut Ctx);

impl<'de> DeserializeSeed<'de> for Edges<'_> {
    type Value = Vec<[usize; 2]>;
    fn deserialize<D: de::Deserializer<'de>>(self, d: D) -> Result<Self::Value, D::Error> {
        d.deserialize_seq(self)
    }
}

impl<'de> Visitor<'de> for Edges<'_> {
    type Value = Vec<[usize; 2]>;
    fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("a list of edges [[i, j], ...]")
    }
    fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<Self::Value, A::Error> {
        let mut out = Vec::new();
        loop {
            let k = out.len();
            let r = seq.next_element_seed(Edge(self.0));
            match at(self.0, Seg::Index(k), r)? {
                Some(e) => out.push(e),
                None => return Ok(out),
            }
        }
    }
}

/// One association row, appended to a flat vector.
struct Row<'a>(&'a mut Ctx, &'a mut Vec<f64>);

impl<'de> DeserializeSeed<'de> for Row<'_> {
    type Value = ();
    fn deserialize<D: de::Deserializer<'de>>(self, d: D) -> Result<(), D::Error> {
        d.deserialize_seq(self)
    }
}

impl<'de> Visitor<'de> for Row<'_> {
    type Value = ();
    fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("a row of probabilities [p, ...]")
    }
    fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<(), A::Error> {
        let mut k = 0;
        loop {
            refuse_past_cap(&mut seq, k, "association entries per row")?;
            let r = seq.next_element_seed(Number);
            match at(self.0, Seg::Index(k), r)? {
                Some(p) => self.1.push(p),
                None => break,
            }
            k += 1;
        }
        self.0.assoc_rows.push(k);
        Ok(())
    }
}

/// The association matrix as rows (`null` = absent), flattened row-major.
struct Association<'c>(&'c mut Ctx);

impl<'de> DeserializeSeed<'de> for Association<'_> {
    type Value = Option<Vec<f64>>;
    fn deserialize<D: de::Deserializer<'de>>(self, d: D) -> Result<Self::Value, D::Error> {
        d.deserialize_option(self)
    }
}

impl<'de> Visitor<'de> for Association<'_> {
    type Value = Option<Vec<f64>>;
    fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("an N x N matrix of probabilities [[p, ...], ...] or null")
    }
    fn visit_none<E: de::Error>(self) -> Result<Self::Value, E> {
        Ok(None)
    }
    fn visit_unit<E: de::Error>(self) -> Result<Self::Value, E> {
        Ok(None)
    }
    fn visit_some<D: de::Deserializer<'de>>(self, d: D) -> Result<Self::Value, D::Error> {
        d.deserialize_seq(self)
    }
    fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<Self::Value, A::Error> {
        self.0.assoc_rows.clear();
        let mut flat = Vec::new();
        loop {
            let k = self.0.assoc_rows.len();
            refuse_past_cap(&mut seq, k, "association rows")?;
            let r = seq.next_element_seed(Row(self.0, &mut flat));
            match at(self.0, Seg::Index(k), r)? {
                Some(()) => {}
                None => return Ok(Some(flat)),
            }
        }
    }
}

// ---------------------------------------------------------------------------------------
// Lanes

const LANE_FIELDS: &[&str] = &["points", "score"];

struct Lane<'c> {
    ctx: &'c mut Ctx,
    index: usize,
}

impl<'de> DeserializeSeed<'de> for Lane<'_> {
    type Value = Centerline;
    fn deserialize<D: de::Deserializer<'de>>(self, d: D) -> Result<Centerline, D::Error> {
        d.deserialize_map(self)
    }
}

impl<'de> Visitor<'de> for Lane<'_> {
    type Value = Centerline;
    fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("a lane object {\"points\": [[x, z], ...]}")
    }
    fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<Centerline, A::Error> {
        let ctx = self.ctx;
        let gt = ctx.kind == SceneKind::GroundTruth;
        let known = if gt { "points" } else { "points, score" };
        let mut points = None;
        let mut score = None;
        let mut has_score = false;
        while let Some(key) = map.next_key_seed(KeySeed(LANE_FIELDS))? {
            match key {
                Key::Known(0) => {
                    if points.is_some() {
                        return Err(duplicate(ctx, "points"));
                    }
                    let r = map.next_value_seed(Points(ctx));
                    points = Some(at(ctx, Seg::Key("points"), r)?);
                }
                Key::Known(_) if !gt => {
                    if has_score {
                        return Err(duplicate(ctx, "score"));
                    }
                    has_score = true;
                    let r = map.next_value_seed(OptNumber);
                    score = at(ctx, Seg::Key("score"), r)?;
                }
                Key::Known(_) => {
                    ctx.err_path.push(Seg::Key("score"));
                    return Err(A::Error::custom(
                        "unexpected score: ground truth has no scores",
                    ));
                }
                Key::Unknown(name) => {
                    unknown_field(ctx, &mut map, name, Level::Lane(self.index), known)?;
                }
            }
        }
        let Some(points) = points else {
            return Err(missing(
                ctx,
                "points",
                "a lane needs its control points [[x, z], ...]",
            ));
        };
        Ok(Centerline { points, score })
    }
}

struct Lanes<'c>(&'c mut Ctx);

impl<'de> DeserializeSeed<'de> for Lanes<'_> {
    type Value = Vec<Centerline>;
    fn deserialize<D: de::Deserializer<'de>>(self, d: D) -> Result<Self::Value, D::Error> {
        d.deserialize_seq(self)
    }
}

impl<'de> Visitor<'de> for Lanes<'_> {
    type Value = Vec<Centerline>;
    fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("a list of lanes")
    }
    fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<Self::Value, A::Error> {
        let mut out = Vec::new();
        loop {
            let index = out.len();
            refuse_past_cap(&mut seq, index, "centerlines")?;
            let r = seq.next_element_seed(Lane { ctx: self.0, index });
            match at(self.0, Seg::Index(index), r)? {
                Some(l) => out.push(l),
                None => return Ok(out),
            }
        }
    }
}

// ---------------------------------------------------------------------------------------
// Objects

const OBJECT_FIELDS: &[&str] = &["class", "center", "length", "width", "yaw", "score"];
const OBJECT_NEEDS: [&str; 5] = [
    "the class name",
    "the box centre [x, z] in metres",
    "the box length in metres",
    "the box width in metres",
    "the heading in radians, [0, pi)",
];

struct ObjectSeed<'c> {
    ctx: &'c mut Ctx,
    index: usize,
}

impl<'de> DeserializeSeed<'de> for ObjectSeed<'_> {
    type Value = Object;
    fn deserialize<D: de::Deserializer<'de>>(self, d: D) -> Result<Object, D::Error> {
        d.deserialize_map(self)
    }
}

impl<'de> Visitor<'de> for ObjectSeed<'_> {
    type Value = Object;
    fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("an object {\"class\", \"center\", \"length\", \"width\", \"yaw\"}")
    }
    fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<Object, A::Error> {
        let ctx = self.ctx;
        let gt = ctx.kind == SceneKind::GroundTruth;
        let known = if gt {
            "class, center, length, width, yaw"
        } else {
            "class, center, length, width, yaw, score"
        };
        let mut class = None;
        let mut center = None;
        let mut dims: [Option<f64>; 3] = [None; 3]; // length, width, yaw
        let mut score = None;
        let mut has_score = false;
        while let Some(key) = map.next_key_seed(KeySeed(OBJECT_FIELDS))? {
            match key {
                Key::Known(0) => {
                    if class.is_some() {
                        return Err(duplicate(ctx, "class"));
                    }
                    let r = map.next_value_seed(Text("a class name (a string)"));
                    class = Some(at(ctx, Seg::Key("class"), r)?);
                }
                Key::Known(1) => {
                    if center.is_some() {
                        return Err(duplicate(ctx, "center"));
                    }
                    let r = map.next_value_seed(Point(ctx));
                    center = Some(at(ctx, Seg::Key("center"), r)?);
                }
                Key::Known(k @ 2..=4) => {
                    let name = OBJECT_FIELDS[k];
                    if dims[k - 2].is_some() {
                        return Err(duplicate(ctx, name));
                    }
                    let r = map.next_value_seed(Number);
                    dims[k - 2] = Some(at(ctx, Seg::Key(name), r)?);
                }
                Key::Known(_) if !gt => {
                    if has_score {
                        return Err(duplicate(ctx, "score"));
                    }
                    has_score = true;
                    let r = map.next_value_seed(OptNumber);
                    score = at(ctx, Seg::Key("score"), r)?;
                }
                Key::Known(_) => {
                    ctx.err_path.push(Seg::Key("score"));
                    return Err(A::Error::custom(
                        "unexpected score: ground truth has no scores",
                    ));
                }
                Key::Unknown(name) => {
                    unknown_field(ctx, &mut map, name, Level::Object(self.index), known)?;
                }
            }
        }
        let Some(class) = class else {
            return Err(missing(ctx, "class", OBJECT_NEEDS[0]));
        };
        let Some(center) = center else {
            return Err(missing(ctx, "center", OBJECT_NEEDS[1]));
        };
        let mut vals = [0.0; 3];
        for k in 0..3 {
            match dims[k] {
                Some(v) => vals[k] = v,
                None => return Err(missing(ctx, OBJECT_FIELDS[k + 2], OBJECT_NEEDS[k + 2])),
            }
        }
        let [length, width, yaw] = vals;
        Ok(Object {
            class,
            center,
            length,
            width,
            yaw,
            score,
        })
    }
}

struct Objects<'c>(&'c mut Ctx);

impl<'de> DeserializeSeed<'de> for Objects<'_> {
    type Value = Vec<Object>;
    fn deserialize<D: de::Deserializer<'de>>(self, d: D) -> Result<Self::Value, D::Error> {
        d.deserialize_seq(self)
    }
}

impl<'de> Visitor<'de> for Objects<'_> {
    type Value = Vec<Object>;
    fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("a list of objects")
    }
    fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<Self::Value, A::Error> {
        let mut out = Vec::new();
        loop {
            let index = out.len();
            let r = seq.next_element_seed(ObjectSeed { ctx: self.0, index });
            match at(self.0, Seg::Index(index), r)? {
                Some(o) => out.push(o),
                None => return Ok(out),
            }
        }
    }
}

// ---------------------------------------------------------------------------------------
// The scene

const SCENE_FIELDS: &[&str] = &[
    "token",
    "lanes",
    "edges",
    "association",
    "objects",
    "visibility",
    "semantic",
];

/// Deserialises one scene. The association's row lengths are left in the context.
pub(crate) struct SceneSeed<'c>(pub &'c mut Ctx);

impl<'de> DeserializeSeed<'de> for SceneSeed<'_> {
    type Value = Scene;
    fn deserialize<D: de::Deserializer<'de>>(self, d: D) -> Result<Scene, D::Error> {
        d.deserialize_map(self)
    }
}

impl<'de> Visitor<'de> for SceneSeed<'_> {
    type Value = Scene;
    fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("a scene object {\"token\": ..., \"lanes\": [...], \"edges\": [...], \"objects\": [...]}")
    }
    fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<Scene, A::Error> {
        let ctx = self.0;
        let gt = ctx.kind == SceneKind::GroundTruth;
        let known = if gt {
            "token, lanes, edges, objects, visibility"
        } else {
            "token, lanes, edges, association, objects, semantic"
        };
        let mut token = None;
        let mut lanes = None;
        let mut edges = None;
        let mut association = None;
        let mut has_association = false;
        let mut objects = None;
        let mut visibility = None;
        let mut has_visibility = false;
        let mut semantic = None;
        let mut has_semantic = false;
        while let Some(key) = map.next_key_seed(KeySeed(SCENE_FIELDS))? {
            match key {
                Key::Known(0) => {
                    if token.is_some() {
                        return Err(duplicate(ctx, "token"));
                    }
                    let r = map.next_value_seed(Text("a token (a string)"));
                    token = Some(at(ctx, Seg::Key("token"), r)?);
                }
                Key::Known(1) => {
                    if lanes.is_some() {
                        return Err(duplicate(ctx, "lanes"));
                    }
                    let r = map.next_value_seed(Lanes(ctx));
                    lanes = Some(at(ctx, Seg::Key("lanes"), r)?);
                }
                Key::Known(2) => {
                    if edges.is_some() {
                        return Err(duplicate(ctx, "edges"));
                    }
                    let r = map.next_value_seed(Edges(ctx));
                    edges = Some(at(ctx, Seg::Key("edges"), r)?);
                }
                Key::Known(3) => {
                    if gt {
                        ctx.err_path.push(Seg::Key("association"));
                        return Err(A::Error::custom(
                            "unexpected association: ground truth has no association probabilities (use edges)",
                        ));
                    }
                    if has_association {
                        return Err(duplicate(ctx, "association"));
                    }
                    has_association = true;
                    let r = map.next_value_seed(Association(ctx));
                    association = at(ctx, Seg::Key("association"), r)?;
                }
                Key::Known(4) => {
                    if objects.is_some() {
                        return Err(duplicate(ctx, "objects"));
                    }
                    let r = map.next_value_seed(Objects(ctx));
                    objects = Some(at(ctx, Seg::Key("objects"), r)?);
                }
                Key::Known(6) => {
                    if gt {
                        ctx.err_path.push(Seg::Key("semantic"));
                        return Err(A::Error::custom(
                            "unexpected semantic map: it belongs to predictions (the refinement net's output)",
                        ));
                    }
                    if has_semantic {
                        return Err(duplicate(ctx, "semantic"));
                    }
                    has_semantic = true;
                    let r = map.next_value_seed(OptSemantic(ctx));
                    semantic = at(ctx, Seg::Key("semantic"), r)?;
                }
                Key::Known(_) => {
                    if has_visibility {
                        return Err(duplicate(ctx, "visibility"));
                    }
                    has_visibility = true;
                    let r = map.next_value_seed(OptText("a path to a PNG mask (a string)"));
                    visibility = at(ctx, Seg::Key("visibility"), r)?;
                }
                Key::Unknown(name) => {
                    unknown_field(ctx, &mut map, name, Level::Scene, known)?;
                }
            }
        }
        let Some(token) = token else {
            return Err(missing(ctx, "token", "every scene needs a token"));
        };
        Ok(Scene {
            token,
            lanes: LaneGraph {
                lanes: lanes.unwrap_or_default(),
                edges: edges.unwrap_or_default(),
                association,
            },
            objects: objects.unwrap_or_default(),
            visibility,
            semantic,
        })
    }
}

// ---------------------------------------------------------------------------------------
// The semantic map reference

const SEMANTIC_FIELDS: &[&str] = &["path", "classes"];

/// `{"path": "...", "classes": ["car", ...]}` or `null`.
struct OptSemantic<'c>(&'c mut Ctx);

impl<'de> DeserializeSeed<'de> for OptSemantic<'_> {
    type Value = Option<SemanticRef>;
    fn deserialize<D: de::Deserializer<'de>>(self, d: D) -> Result<Self::Value, D::Error> {
        d.deserialize_option(self)
    }
}

impl<'de> Visitor<'de> for OptSemantic<'_> {
    type Value = Option<SemanticRef>;
    fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("a semantic map {\"path\": \"...png\", \"classes\": [...]} or null")
    }
    fn visit_none<E: de::Error>(self) -> Result<Self::Value, E> {
        Ok(None)
    }
    fn visit_unit<E: de::Error>(self) -> Result<Self::Value, E> {
        Ok(None)
    }
    fn visit_some<D: de::Deserializer<'de>>(self, d: D) -> Result<Self::Value, D::Error> {
        d.deserialize_map(self)
    }
    fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<Self::Value, A::Error> {
        let ctx = self.0;
        let mut path = None;
        let mut classes = None;
        while let Some(key) = map.next_key_seed(KeySeed(SEMANTIC_FIELDS))? {
            match key {
                Key::Known(0) => {
                    if path.is_some() {
                        return Err(duplicate(ctx, "path"));
                    }
                    let r = map.next_value_seed(Text("a path to a PNG (a string)"));
                    path = Some(at(ctx, Seg::Key("path"), r)?);
                }
                Key::Known(_) => {
                    if classes.is_some() {
                        return Err(duplicate(ctx, "classes"));
                    }
                    let r = map.next_value_seed(Names(ctx));
                    classes = Some(at(ctx, Seg::Key("classes"), r)?);
                }
                Key::Unknown(name) => {
                    unknown_field(ctx, &mut map, name, Level::Semantic, "path, classes")?;
                }
            }
        }
        let Some(path) = path else {
            return Err(missing(
                ctx,
                "path",
                "the PNG's path, relative to the scene file",
            ));
        };
        let Some(classes) = classes else {
            return Err(missing(ctx, "classes", "the class of each plane, in order"));
        };
        Ok(Some(SemanticRef { path, classes }))
    }
}

/// A list of class names.
struct Names<'c>(&'c mut Ctx);

impl<'de> DeserializeSeed<'de> for Names<'_> {
    type Value = Vec<String>;
    fn deserialize<D: de::Deserializer<'de>>(self, d: D) -> Result<Self::Value, D::Error> {
        d.deserialize_seq(self)
    }
}

impl<'de> Visitor<'de> for Names<'_> {
    type Value = Vec<String>;
    fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("a list of class names")
    }
    fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<Self::Value, A::Error> {
        let mut out = Vec::new();
        loop {
            let r = seq.next_element_seed(Text("a class name (a string)"));
            match at(self.0, Seg::Index(out.len()), r)? {
                Some(n) => out.push(n),
                None => return Ok(out),
            }
        }
    }
}
