//! The map_server YAML file: YAML (block or flow style) read by serde-saphyr into a
//! tree that remembers the line of every node, then checked key by key in document
//! order, so the first problem in the file is the one reported, with its line.

use super::MapError;
use serde::de::{Deserialize, Deserializer, MapAccess, SeqAccess, Visitor};
use serde_saphyr::{
    DuplicateKeyPolicy, MessageFormatter, NonFiniteFloatPolicy, Spanned, UserMessageFormatter,
};
use shared_types::params::escape_controls;
use std::fmt;

/// How map_server interprets pixel values (`mode`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    /// Free / occupied / unknown by the thresholds (the default).
    Trinary,
    /// Like trinary, with grey levels between the thresholds (treated as occupied here).
    Scale,
}

/// The keys of a map_server YAML file.
#[derive(Debug, Clone, PartialEq)]
pub struct MapMeta {
    /// Image path, relative to the YAML file.
    pub image: String,
    /// Metres per pixel.
    pub resolution: f64,
    /// Pose `[x, y, yaw]` of the lower-left pixel's corner in the map frame.
    pub origin: [f64; 3],
    /// Occupancy probability above which a pixel is occupied.
    pub occupied_thresh: f64,
    /// Occupancy probability below which a pixel is free.
    pub free_thresh: f64,
    /// Whether white means occupied.
    pub negate: bool,
    /// Interpretation mode.
    pub mode: Mode,
}

/// Occupancy of one pixel.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Cell {
    /// `p < free_thresh`.
    Free,
    /// `p > occupied_thresh`.
    Occupied,
    /// Neither.
    Unknown,
}

const KEYS: [&str; 7] = [
    "image",
    "resolution",
    "origin",
    "occupied_thresh",
    "free_thresh",
    "negate",
    "mode",
];

/// A YAML node and the (1-based) line it starts on.
#[derive(Debug)]
struct Node {
    line: usize,
    value: Value,
}

/// A YAML value as the checks need it: scalars keep the type YAML 1.2 gives them, and
/// mapping entries stay in document order, repeated keys included.
#[derive(Debug)]
enum Value {
    Null,
    Bool(bool),
    Int(i64),
    Float(f64),
    Str(String),
    Seq(Vec<Node>),
    Map(Vec<(Node, Node)>),
}

impl<'de> Deserialize<'de> for Node {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let s = Spanned::<Value>::deserialize(d)?;
        Ok(Node {
            line: usize::try_from(s.referenced.line()).unwrap_or(usize::MAX),
            value: s.value,
        })
    }
}

impl<'de> Deserialize<'de> for Value {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        d.deserialize_any(ValueVisitor)
    }
}

struct ValueVisitor;

impl<'de> Visitor<'de> for ValueVisitor {
    type Value = Value;

    fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("a YAML value")
    }
    fn visit_unit<E>(self) -> Result<Value, E> {
        Ok(Value::Null)
    }
    fn visit_none<E>(self) -> Result<Value, E> {
        Ok(Value::Null)
    }
    fn visit_bool<E>(self, v: bool) -> Result<Value, E> {
        Ok(Value::Bool(v))
    }
    fn visit_i64<E>(self, v: i64) -> Result<Value, E> {
        Ok(Value::Int(v))
    }
    fn visit_u64<E>(self, v: u64) -> Result<Value, E> {
        Ok(i64::try_from(v).map_or(Value::Float(v as f64), Value::Int))
    }
    fn visit_i128<E>(self, v: i128) -> Result<Value, E> {
        Ok(i64::try_from(v).map_or(Value::Float(v as f64), Value::Int))
    }
    fn visit_u128<E>(self, v: u128) -> Result<Value, E> {
        Ok(i64::try_from(v).map_or(Value::Float(v as f64), Value::Int))
    }
    fn visit_f64<E>(self, v: f64) -> Result<Value, E> {
        Ok(Value::Float(v))
    }
    fn visit_str<E>(self, v: &str) -> Result<Value, E> {
        Ok(Value::Str(v.to_string()))
    }
    fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<Value, A::Error> {
        let mut items = Vec::new();
        while let Some(item) = seq.next_element()? {
            items.push(item);
        }
        Ok(Value::Seq(items))
    }
    fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<Value, A::Error> {
        let mut entries = Vec::new();
        while let Some(entry) = map.next_entry()? {
            entries.push(entry);
        }
        Ok(Value::Map(entries))
    }
}

/// The value as it would be written in flow style, for messages.
impl fmt::Display for Value {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let list = |f: &mut fmt::Formatter<'_>, items: &mut dyn Iterator<Item = String>| {
            let items: Vec<String> = items.collect();
            f.write_str(&items.join(", "))
        };
        match self {
            Value::Null => Ok(()),
            Value::Bool(b) => write!(f, "{b}"),
            Value::Int(i) => write!(f, "{i}"),
            Value::Float(x) => write!(f, "{x}"),
            Value::Str(s) => f.write_str(s),
            Value::Seq(items) => {
                f.write_str("[")?;
                list(f, &mut items.iter().map(|n| n.value.to_string()))?;
                f.write_str("]")
            }
            Value::Map(entries) => {
                f.write_str("{")?;
                list(
                    f,
                    &mut entries
                        .iter()
                        .map(|(k, v)| format!("{}: {}", k.value, v.value)),
                )?;
                f.write_str("}")
            }
        }
    }
}

/// Parser settings: repeated keys and non-finite numbers reach the checks below (which
/// name them), and only `true`/`false` are booleans (YAML 1.2), so `mode: no` is the
/// string it looks like.
fn options() -> serde_saphyr::Options {
    serde_saphyr::options! {
        with_snippet: false,
        duplicate_keys: DuplicateKeyPolicy::PassThrough,
        non_finite_float_policy: NonFiniteFloatPolicy::PassThrough,
        strict_booleans: true,
    }
}

/// A problem with the value at `line`; the message is echoed through `escape_controls`,
/// so a `\r` or an escape code from the file cannot break the one-line message.
fn at(line: usize, message: String) -> MapError {
    MapError::Yaml {
        line,
        message: escape_controls(&message),
    }
}

impl MapError {
    fn syntax(e: serde_saphyr::Error) -> MapError {
        MapError::Syntax {
            line: e
                .location()
                .and_then(|l| usize::try_from(l.line()).ok())
                .filter(|&l| l > 0),
            message: escape_controls(&UserMessageFormatter.format_message(&e)),
            source: Box::new(e),
        }
    }
}

/// The checks of one key's value.
struct Entry<'a> {
    key: &'static str,
    node: &'a Node,
}

impl Entry<'_> {
    fn err(&self, problem: impl fmt::Display) -> MapError {
        at(self.node.line, format!("{}: {problem}", self.key))
    }

    /// A finite number: a YAML number, or a string that reads as one (map_server's
    /// yaml-cpp converts scalars by their text, so `"0.05"` and `nan` are numbers too).
    fn number_of(&self, node: &Node) -> Result<f64, MapError> {
        let x = match &node.value {
            Value::Int(i) => Some(*i as f64),
            Value::Float(x) => Some(*x),
            Value::Str(s) => s.trim().parse().ok(),
            _ => None,
        };
        match x {
            None => Err(self.err(format_args!("expected a number, found '{}'", node.value))),
            Some(x) if !x.is_finite() => Err(self.err(format_args!("{x} is not finite"))),
            Some(x) => Ok(x),
        }
    }

    fn number(&self) -> Result<f64, MapError> {
        self.number_of(self.node)
    }

    fn unit(&self) -> Result<f64, MapError> {
        let x = self.number()?;
        if (0.0..=1.0).contains(&x) {
            Ok(x)
        } else {
            Err(self.err(format_args!("{x} is outside [0, 1]")))
        }
    }

    fn text(&self) -> Option<&str> {
        match &self.node.value {
            Value::Str(s) => Some(s),
            _ => None,
        }
    }
}

impl MapMeta {
    /// Parses the YAML text of a map_server map (see the [module documentation](super)).
    pub fn parse(text: &str) -> Result<Self, MapError> {
        let root: Node =
            serde_saphyr::from_str_with_options(text, options()).map_err(MapError::syntax)?;
        let entries = match root.value {
            Value::Null => Vec::new(),
            Value::Map(entries) => entries,
            other => {
                return Err(at(
                    root.line,
                    format!("expected 'key: value' lines, found '{other}'"),
                ));
            }
        };
        let mut image = None;
        let mut resolution = None;
        let mut origin = None;
        let mut occ = None;
        let mut free = None;
        let mut negate = None;
        let mut mode = Mode::Trinary;
        // The line of each key's value, 0 while unseen.
        let mut seen = [0usize; 7];
        for (k, node) in &entries {
            let name = match &k.value {
                Value::Str(s) => s.as_str(),
                _ => "",
            };
            let Some(i) = KEYS.iter().position(|&key| key == name) else {
                return Err(at(
                    k.line,
                    format!(
                        "unknown key '{}' (expected one of {})",
                        k.value,
                        KEYS.join(", ")
                    ),
                ));
            };
            let e = Entry { key: KEYS[i], node };
            if seen[i] != 0 {
                return Err(at(
                    k.line,
                    format!("{}: repeated (first on line {})", e.key, seen[i]),
                ));
            }
            seen[i] = node.line;
            match e.key {
                "image" => match e.text() {
                    Some("") => return Err(e.err("empty path")),
                    Some(path) => image = Some(path.to_string()),
                    None => {
                        return Err(e.err(format_args!("expected a path, found '{}'", node.value)));
                    }
                },
                "resolution" => {
                    let x = e.number()?;
                    if x <= 0.0 {
                        return Err(e.err(format_args!("{x} must be > 0")));
                    }
                    resolution = Some(x);
                }
                "origin" => {
                    let Value::Seq(items) = &node.value else {
                        return Err(
                            e.err(format_args!("expected [x, y, yaw], found '{}'", node.value))
                        );
                    };
                    let [x, y, yaw] = items.as_slice() else {
                        return Err(e.err(format_args!(
                            "expected 3 numbers [x, y, yaw], found {}",
                            items.len()
                        )));
                    };
                    origin = Some([e.number_of(x)?, e.number_of(y)?, e.number_of(yaw)?]);
                }
                "occupied_thresh" => occ = Some(e.unit()?),
                "free_thresh" => free = Some(e.unit()?),
                "negate" => {
                    negate = Some(match &node.value {
                        Value::Int(0) | Value::Bool(false) => false,
                        Value::Int(1) | Value::Bool(true) => true,
                        Value::Str(s) if s == "0" || s == "false" => false,
                        Value::Str(s) if s == "1" || s == "true" => true,
                        v => return Err(e.err(format_args!("expected 0 or 1, found '{v}'"))),
                    })
                }
                _ => {
                    mode = match e.text() {
                        Some("trinary") => Mode::Trinary,
                        Some("scale") => Mode::Scale,
                        Some("raw") => {
                            return Err(e.err("raw is not supported (use trinary or scale)"));
                        }
                        _ => {
                            return Err(e.err(format_args!(
                                "expected trinary, scale or raw, found '{}'",
                                node.value
                            )));
                        }
                    }
                }
            }
        }
        let meta = MapMeta {
            image: image.ok_or(MapError::Missing("image"))?,
            resolution: resolution.ok_or(MapError::Missing("resolution"))?,
            origin: origin.ok_or(MapError::Missing("origin"))?,
            occupied_thresh: occ.ok_or(MapError::Missing("occupied_thresh"))?,
            free_thresh: free.ok_or(MapError::Missing("free_thresh"))?,
            negate: negate.ok_or(MapError::Missing("negate"))?,
            mode,
        };
        if meta.free_thresh >= meta.occupied_thresh {
            return Err(at(
                seen[4],
                format!(
                    "free_thresh: {} must be < occupied_thresh {}",
                    meta.free_thresh, meta.occupied_thresh
                ),
            ));
        }
        if meta.origin[2] != 0.0 {
            return Err(at(
                seen[2],
                format!(
                    "origin: yaw {} is not supported (only axis-aligned maps, yaw 0)",
                    meta.origin[2]
                ),
            ));
        }
        Ok(meta)
    }

    /// The occupancy of a pixel value under these thresholds.
    pub fn classify(&self, value: u8) -> Cell {
        let v = f64::from(value);
        let p = if self.negate {
            v / 255.0
        } else {
            (255.0 - v) / 255.0
        };
        if p > self.occupied_thresh {
            Cell::Occupied
        } else if p < self.free_thresh {
            Cell::Free
        } else {
            Cell::Unknown
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const YAML: &str = "image: tiny.pgm\nresolution: 0.5\norigin: [-1.0, 2.0, 0.0]\n\
        occupied_thresh: 0.65\nfree_thresh: 0.196\nnegate: 0\n";

    fn yaml_err(text: &str) -> String {
        let e = MapMeta::parse(text).unwrap_err();
        let m = e.to_string();
        assert!(!m.contains(['\n', '\r']), "{m}");
        m
    }

    #[test]
    fn yaml_parses_with_comments_and_quotes() {
        let m = MapMeta::parse(&format!("---\n# a map\n{YAML}mode: trinary # default\n")).unwrap();
        assert_eq!(m.image, "tiny.pgm");
        assert_eq!(m.origin, [-1.0, 2.0, 0.0]);
        assert_eq!(m.mode, Mode::Trinary);
        assert!(!m.negate);
        let m = MapMeta::parse(&YAML.replace("tiny.pgm", "'my map.pgm'")).unwrap();
        assert_eq!(m.image, "my map.pgm");
        // map_server reads scalars by their text: quoted numbers and true/false count.
        let m = MapMeta::parse(
            &YAML
                .replace("0.5", "\"0.5\"")
                .replace("negate: 0", "negate: true"),
        )
        .unwrap();
        assert_eq!(m.resolution, 0.5);
        assert!(m.negate);
    }

    #[test]
    fn flow_style_yaml_parses_like_block_style() {
        let flow = "{image: tiny.pgm, resolution: 0.5, origin: [-1, 2, 0],\n \
            occupied_thresh: 0.65, free_thresh: 0.196, negate: 0, mode: scale}\n";
        let m = MapMeta::parse(flow).unwrap();
        let block = MapMeta::parse(YAML).unwrap();
        assert_eq!(
            m,
            MapMeta {
                mode: Mode::Scale,
                ..block
            }
        );
        // Checks in flow style name the line of the value.
        assert_eq!(
            yaml_err(&flow.replace("0.196", "0.9")),
            "map yaml line 2: free_thresh: 0.9 must be < occupied_thresh 0.65"
        );
        assert_eq!(
            yaml_err("{image: a.pgm, speed: 3}"),
            "map yaml line 1: unknown key 'speed' (expected one of image, resolution, \
             origin, occupied_thresh, free_thresh, negate, mode)"
        );
    }

    #[test]
    fn yaml_errors_name_key_and_line() {
        assert_eq!(
            yaml_err(&format!("{YAML}speed: 3\n")),
            "map yaml line 7: unknown key 'speed' (expected one of image, resolution, origin, \
             occupied_thresh, free_thresh, negate, mode)"
        );
        assert_eq!(
            yaml_err(&YAML.replace("0.65", "1.5")),
            "map yaml line 4: occupied_thresh: 1.5 is outside [0, 1]"
        );
        assert_eq!(
            yaml_err(&YAML.replace("0.196", "0.7")),
            "map yaml line 5: free_thresh: 0.7 must be < occupied_thresh 0.65"
        );
        assert_eq!(
            yaml_err(&YAML.replace("image: tiny.pgm\n", "")),
            "map yaml: missing key 'image'"
        );
        assert_eq!(
            yaml_err(&YAML.replace("0.5", "0")),
            "map yaml line 2: resolution: 0 must be > 0"
        );
        for nan in ["nan", ".nan", "\"NaN\""] {
            assert_eq!(
                yaml_err(&YAML.replace("0.5", nan)),
                "map yaml line 2: resolution: NaN is not finite"
            );
        }
        assert_eq!(
            yaml_err(&YAML.replace("0.5", "1e400")),
            "map yaml line 2: resolution: inf is not finite"
        );
        assert_eq!(
            yaml_err(&YAML.replace("0.5", "fine")),
            "map yaml line 2: resolution: expected a number, found 'fine'"
        );
        assert_eq!(
            yaml_err(&YAML.replace("0.5", "[0.5, {a: 1}]")),
            "map yaml line 2: resolution: expected a number, found '[0.5, {a: 1}]'"
        );
        assert_eq!(
            yaml_err(&YAML.replace("negate: 0", "negate: 2")),
            "map yaml line 6: negate: expected 0 or 1, found '2'"
        );
        assert_eq!(
            yaml_err(&YAML.replace("negate: 0", "negate: \"0\\r1\"")),
            "map yaml line 6: negate: expected 0 or 1, found '0\\r1'"
        );
        assert!(yaml_err(&YAML.replace(", 0.0]", ", 0.3]")).contains("line 3: origin: yaw 0.3"));
        assert!(yaml_err(&YAML.replace(", 0.0]", "]")).contains("line 3: origin: expected 3"));
        assert!(yaml_err(&YAML.replace(", 0.0]", ", x]")).contains("line 3: origin: expected a"));
        assert!(yaml_err(&format!("{YAML}mode: raw\n")).contains("line 7: mode: raw"));
        assert!(yaml_err(&format!("{YAML}mode: no\n")).contains("found 'no'"));
        assert_eq!(
            yaml_err(&format!("{YAML}negate: 1\n")),
            "map yaml line 7: negate: repeated (first on line 6)"
        );
        assert_eq!(
            yaml_err("- image\n"),
            "map yaml line 1: expected 'key: value' lines, found '[image]'"
        );
        assert_eq!(yaml_err(""), "map yaml: missing key 'image'");
    }

    #[test]
    fn yaml_syntax_errors_are_one_line_with_the_line() {
        assert_eq!(
            yaml_err("image: a.pgm\norigin: [0, 0\n"),
            "map yaml line 2: unclosed bracket '['"
        );
        let e = yaml_err("image: a.pgm\n---\nimage: b.pgm\n");
        assert!(e.starts_with("map yaml line 3: "), "{e}");
        // Control characters from the file are echoed escaped.
        let e = yaml_err("spe\u{1b}[2Jed: 1\r5\n");
        assert!(e.starts_with("map yaml line 1: "), "{e}");
        assert!(!e.contains('\u{1b}'), "{e}");
        // An alias bomb is cut off by the parser's budget.
        let mut bomb = String::from("a: &a [x, x, x, x, x, x, x, x, x, x]\n");
        for k in 1..12 {
            let p = (b'a' + k - 1) as char;
            let c = (b'a' + k) as char;
            bomb += &format!(
                "{c}: &{c} [*{p}, *{p}, *{p}, *{p}, *{p}, *{p}, *{p}, *{p}, *{p}, *{p}]\n"
            );
        }
        let e = yaml_err(&bomb);
        assert!(e.starts_with("map yaml line "), "{e}");
    }

    #[test]
    fn thresholds_and_negate_classify_like_map_server() {
        let mut m = MapMeta::parse(YAML).unwrap();
        // p = (255 - v) / 255: black occupied, white free, mid-grey unknown.
        assert_eq!(m.classify(0), Cell::Occupied);
        assert_eq!(m.classify(255), Cell::Free);
        assert_eq!(m.classify(205), Cell::Unknown); // p = 0.196..., not < 0.196
        assert_eq!(m.classify(206), Cell::Free);
        assert_eq!(m.classify(89), Cell::Occupied); // p = 0.651
        assert_eq!(m.classify(90), Cell::Unknown); // p = 0.647
        m.negate = true;
        assert_eq!(m.classify(0), Cell::Free);
        assert_eq!(m.classify(255), Cell::Occupied);
        assert_eq!(m.classify(128), Cell::Unknown);
    }
}
