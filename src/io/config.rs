//! The YAML job configuration (schema version 1).
//!
//! A config lists one or more jobs; each job is a set of registered scans
//! (from a Stanford `.conf` file, an explicit `scans:` list, or both), the
//! scans to denoise, where to write the results, and the algorithm
//! parameters. `docs/config.md` is the user-facing reference.
//!
//! Loading happens in two passes:
//!
//! 1. serde-saphyr parses the text (strict YAML 1.2 booleans, so `yes`/`no`
//!    stay strings) into a tree whose every key and value carries its line
//!    and column. A YAML syntax error stops here with serde-saphyr's message
//!    and location.
//! 2. The tree is checked against the schema: unknown keys, repeated keys,
//!    missing fields, wrong types, pose rules, names, `denoise` entries,
//!    output paths, and the parameter rules of [`Params::problems`] on every
//!    job's merged parameters. Every problem found is collected and reported
//!    together, each with the line and column of the offending key or value
//!    and its field path (`jobs[0].params.grid.window`).
//!
//! Parameters merge field by field: [`Params::default`] ← top-level `params`
//! ← the job's `params`. Relative paths resolve against the config file's
//! folder; the resolved paths are absolute.

use std::collections::{HashMap, HashSet};
use std::fmt;
use std::path::{Component, Path, PathBuf};

use serde::de::{Deserialize, Deserializer, MapAccess, SeqAccess, Visitor};
use serde_saphyr::{Location, Spanned};

use crate::io::conf::{self, ConfError};
use crate::params::{
    AdaptiveRadius, ConsensusHeights, CreaseSharpen, CreaseSnap, DisagreementScale, FusionMode,
    Interpolation, LastStep, MoveDirection, NoiseSigma, NonFinitePolicy, NormalMethod, OwnHeight,
    Params, RegistrationMode, ThinParts, Triangulation, Twicing, UpdateMode,
};
use crate::scanset::Pose;

/// The only schema version this reader understands (`version: 1`).
pub const CONFIG_VERSION: u32 = 1;

/// A validated config: one entry per job, in file order.
#[derive(Debug, Clone, PartialEq)]
pub struct Config {
    /// The config file, as given to [`load_config`] / [`parse_config`].
    pub path: PathBuf,
    /// The jobs, in file order.
    pub jobs: Vec<JobSpec>,
}

/// One validated job.
#[derive(Debug, Clone, PartialEq)]
pub struct JobSpec {
    /// Unique, non-empty, safe as a file name.
    pub name: String,
    /// Stanford `.conf` scans first (in file order), then the `scans:` list.
    pub scans: Vec<ScanSpec>,
    /// Sorted, distinct indices into `scans` of the scans to denoise.
    pub targets: Vec<usize>,
    /// Where the results go.
    pub output: OutputSpec,
    /// Merged and validated parameters.
    pub params: Params,
    /// What the loader noticed and skipped (a `.conf`'s support meshes), for the report.
    pub notes: Vec<String>,
    /// `tiles:`: run the job as cubes of this grid, each with a halo (`crate::tiles`).
    pub tiles: Option<TileSpec>,
}

/// A job's `tiles:` entry: cubes of edge `size` (world units) on a grid from the job's
/// local origin (`crate::job::local_origin`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TileSpec {
    /// The cube edge, world units: positive and finite.
    pub size: f64,
}

/// One scan of a job.
#[derive(Debug, Clone, PartialEq)]
pub struct ScanSpec {
    /// Unique within the job; the file stem unless given.
    pub name: String,
    /// The scan file, resolved to an absolute path (not checked for existence).
    pub path: PathBuf,
    /// Sensor frame → world frame.
    pub pose: Pose,
    /// Channel weight (> 0, finite), if given.
    pub weight: Option<f64>,
    /// This scan's noise level σ_c, world units (> 0), if given.
    pub noise_sigma: Option<f64>,
    /// Which part of `path` the scan is (a PLY file, one Data3D of an E57 file, a strip of
    /// a LAS/LAZ file).
    pub source: ScanSource,
}

/// Where in its file a scan's points are.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ScanSource {
    /// The whole PLY file.
    #[default]
    Ply,
    /// Data3D `index` of an E57 file (the job's `e57:`).
    E57 {
        /// 0-based Data3D index.
        index: usize,
    },
    /// Points of a LAS/LAZ file: those with one `point_source_id` (the job's `las:`), or
    /// all of them (a `scans:` entry naming a `.las`/`.laz` file).
    Las {
        /// The strip, or `None` for the whole file.
        point_source_id: Option<u16>,
    },
}

/// Where a job writes its results.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct OutputSpec {
    /// All target points, in the world frame, in one PLY file.
    pub merged: Option<PathBuf>,
    /// Folder for one PLY per target scan, each in its own sensor frame.
    pub per_scan_dir: Option<PathBuf>,
    /// Write ASCII PLY instead of binary little endian.
    pub ascii: bool,
    /// A config (YAML) with the job's scans and their poses after the registration's
    /// rigid correction (`output.poses`, [`crate::io::poses`]).
    pub poses: Option<PathBuf>,
    /// One E57 file with every scan of the job (targets denoised), each a Data3D with its
    /// pose (`output.e57`, [`crate::io::e57`]).
    pub e57: Option<PathBuf>,
    /// One LAS/LAZ file with every scan of the job (targets denoised), records as read
    /// (`output.las`, [`crate::io::las`]).
    pub las: Option<PathBuf>,
}

impl OutputSpec {
    /// The per-scan output file of scan `scan_name`: `<per_scan_dir>/<scan_name>.ply`,
    /// or `None` when no `per_scan_dir` is configured.
    pub fn per_scan_path(&self, scan_name: &str) -> Option<PathBuf> {
        self.per_scan_dir
            .as_ref()
            .map(|dir| dir.join(format!("{scan_name}.ply")))
    }
}

/// Why a config could not be loaded.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The config file could not be read.
    #[error("cannot read config {}: {source}", path.display())]
    Io {
        /// The config file.
        path: PathBuf,
        /// The underlying error.
        source: std::io::Error,
    },
    /// The config was read but is not valid; every problem found is listed.
    #[error("{}", render_problems(path, problems))]
    Invalid {
        /// The config file.
        path: PathBuf,
        /// All problems found, in file order.
        problems: Vec<ConfigProblem>,
    },
}

impl ConfigError {
    /// The problems of a [`ConfigError::Invalid`] error; empty for I/O errors.
    pub fn problems(&self) -> &[ConfigProblem] {
        match self {
            ConfigError::Io { .. } => &[],
            ConfigError::Invalid { problems, .. } => problems,
        }
    }
}

/// One problem in a config file.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub struct ConfigProblem {
    /// 1-based line in the config file, when known.
    pub line: Option<usize>,
    /// 1-based column in the config file, when known.
    pub column: Option<usize>,
    /// Field path such as `jobs[0].params.grid.window`; empty for YAML syntax errors.
    pub field: String,
    /// What is wrong and what was expected.
    pub message: String,
}

fn render_problems(path: &Path, problems: &[ConfigProblem]) -> String {
    let mut out = String::new();
    for (k, p) in problems.iter().enumerate() {
        if k > 0 {
            out.push('\n');
        }
        out.push_str(&path.display().to_string());
        if let Some(line) = p.line {
            out.push_str(&format!(":{line}"));
            if let Some(column) = p.column {
                out.push_str(&format!(":{column}"));
            }
        }
        out.push_str(": ");
        if !p.field.is_empty() {
            out.push_str(&p.field);
            out.push_str(": ");
        }
        out.push_str(&p.message);
    }
    out
}

/// Largest config file read (bytes): 16 MiB. A larger one is refused after reading one
/// byte more than this.
pub const MAX_CONFIG_BYTES: u64 = 16 << 20;

/// Reads, parses and validates the config file at `path` (of at most [`MAX_CONFIG_BYTES`]).
pub fn load_config(path: &Path) -> Result<Config, ConfigError> {
    let text =
        crate::io::read_text_limited(path, MAX_CONFIG_BYTES, "config").map_err(|source| {
            ConfigError::Io {
                path: path.to_path_buf(),
                source,
            }
        })?;
    parse_config(&text, path)
}

/// Parses and validates config text. `path` names the file in messages, and
/// relative paths resolve against its parent folder. Stanford `.conf` files
/// named by `stanford_conf` are read from disk; scan files are not touched
/// (apart from resolving symbolic links when comparing outputs with inputs).
pub fn parse_config(text: &str, path: &Path) -> Result<Config, ConfigError> {
    let options = serde_saphyr::options! {
        strict_booleans: true,
        // Repeated keys reach the checker, which reports every one with its field path.
        duplicate_keys: serde_saphyr::DuplicateKeyPolicy::PassThrough,
        // `.nan` / `.inf` reach the checker too, which refuses them per field.
        non_finite_float_policy: serde_saphyr::NonFiniteFloatPolicy::PassThrough,
    };
    let invalid = |problems| ConfigError::Invalid {
        path: path.to_path_buf(),
        problems,
    };
    let root: Node = match serde_saphyr::from_str_with_options(text, options) {
        Ok(root) => root,
        Err(err) => return Err(invalid(vec![syntax_problem(&err)])),
    };
    let mut cx = Checker::new(path);
    let jobs = cx.check_document(&root);
    let mut problems = cx.problems;
    if problems.is_empty() {
        return Ok(Config {
            path: path.to_path_buf(),
            jobs,
        });
    }
    // Top-level parameter problems are found once per job; keep one of each (in linear
    // time: a config can have a problem per node).
    let mut seen: HashSet<ConfigProblem> = HashSet::with_capacity(problems.len());
    let mut unique: Vec<ConfigProblem> = Vec::with_capacity(problems.len());
    for p in problems.drain(..) {
        if seen.insert(p.clone()) {
            unique.push(p);
        }
    }
    unique.sort_by_key(|p| (p.line.unwrap_or(usize::MAX), p.column.unwrap_or(0)));
    Err(invalid(unique))
}

fn syntax_problem(err: &serde_saphyr::Error) -> ConfigProblem {
    use serde_saphyr::MessageFormatter;
    let loc = err
        .location()
        .map(|l| Loc::from_location(&l))
        .unwrap_or_default();
    let bare = err.without_snippet();
    let message: String = serde_saphyr::DefaultMessageFormatter
        .format_message(bare)
        .chars()
        .map(|c| if c.is_control() { ' ' } else { c })
        .collect();
    ConfigProblem {
        line: loc.line,
        column: loc.column,
        field: String::new(),
        message: format!("invalid YAML: {message}"),
    }
}

// ---------------------------------------------------------------------------
// The located YAML tree.

type Node = Spanned<Value>;
type Key = Spanned<String>;

/// A YAML value whose children carry their locations.
#[derive(Debug, Clone)]
enum Value {
    Null,
    Bool(bool),
    Int(i128),
    Float(f64),
    Str(String),
    Seq(Vec<Node>),
    Map(Vec<(Key, Node)>),
}

impl<'de> Deserialize<'de> for Value {
    fn deserialize<D: Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        deserializer.deserialize_any(ValueVisitor)
    }
}

struct ValueVisitor;

impl<'de> Visitor<'de> for ValueVisitor {
    type Value = Value;

    fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
        f.write_str("a YAML value")
    }
    fn visit_unit<E>(self) -> Result<Value, E> {
        Ok(Value::Null)
    }
    fn visit_none<E>(self) -> Result<Value, E> {
        Ok(Value::Null)
    }
    fn visit_some<D: Deserializer<'de>>(self, d: D) -> Result<Value, D::Error> {
        Value::deserialize(d)
    }
    fn visit_bool<E>(self, v: bool) -> Result<Value, E> {
        Ok(Value::Bool(v))
    }
    fn visit_i64<E>(self, v: i64) -> Result<Value, E> {
        Ok(Value::Int(v.into()))
    }
    fn visit_u64<E>(self, v: u64) -> Result<Value, E> {
        Ok(Value::Int(v.into()))
    }
    fn visit_i128<E>(self, v: i128) -> Result<Value, E> {
        Ok(Value::Int(v))
    }
    fn visit_u128<E>(self, v: u128) -> Result<Value, E> {
        Ok(i128::try_from(v).map_or(Value::Float(v as f64), Value::Int))
    }
    fn visit_f64<E>(self, v: f64) -> Result<Value, E> {
        Ok(Value::Float(v))
    }
    fn visit_str<E>(self, v: &str) -> Result<Value, E> {
        Ok(Value::Str(v.to_owned()))
    }
    fn visit_string<E>(self, v: String) -> Result<Value, E> {
        Ok(Value::Str(v))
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

/// A line and column in the config file (1-based; `None` when unknown).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
struct Loc {
    line: Option<usize>,
    column: Option<usize>,
}

impl Loc {
    fn from_location(l: &Location) -> Loc {
        let line = usize::try_from(l.line()).ok().filter(|&v| v > 0);
        let column = usize::try_from(l.column()).ok().filter(|&v| v > 0);
        match line {
            Some(_) => Loc { line, column },
            None => Loc::default(),
        }
    }
    fn of<T>(s: &Spanned<T>) -> Loc {
        Loc::from_location(&s.referenced)
    }
    fn describe(&self) -> String {
        match (self.line, self.column) {
            (Some(l), Some(c)) => format!("line {l}, column {c}"),
            (Some(l), None) => format!("line {l}"),
            _ => "an unknown place".to_string(),
        }
    }
}

fn describe(v: &Value) -> String {
    match v {
        Value::Null => "an empty value (null)".to_string(),
        Value::Bool(b) => format!("the boolean `{b}`"),
        Value::Int(i) => format!("the integer {i}"),
        Value::Float(f) => format!("the number {f}"),
        Value::Str(s) => {
            let shown: String = s.chars().take(60).collect();
            let more = if s.chars().count() > 60 { "…" } else { "" };
            format!("the string `{shown}{more}`")
        }
        Value::Seq(items) => format!("a list of {} item{}", items.len(), plural(items.len())),
        Value::Map(_) => "a mapping".to_string(),
    }
}

/// `s` with control characters (newlines, tabs, escape sequences, ...) written as escapes
/// (`\n`, `\u{1b}`), so that a problem quoting a key or value from the config stays on one
/// line and cannot drive the terminal (found by fuzzing:
/// `fuzz/regressions/config/newlines-in-quoted-value.yaml`).
fn escape_controls(s: String) -> String {
    if !s.chars().any(char::is_control) {
        return s;
    }
    let mut out = String::with_capacity(s.len() + 8);
    for c in s.chars() {
        if c.is_control() {
            out.extend(c.escape_default());
        } else {
            out.push(c);
        }
    }
    out
}

fn plural(n: usize) -> &'static str {
    if n == 1 {
        ""
    } else {
        "s"
    }
}

/// YAML 1.1 boolean spellings that strict YAML 1.2 parsing keeps as strings.
fn is_yaml11_bool(s: &str) -> bool {
    matches!(
        s.to_ascii_lowercase().as_str(),
        "yes" | "no" | "on" | "off" | "y" | "n"
    )
}

fn join(path: &str, key: &str) -> String {
    if path.is_empty() {
        key.to_string()
    } else {
        format!("{path}.{key}")
    }
}

fn index(path: &str, i: usize) -> String {
    format!("{path}[{i}]")
}

/// The checked entries of one mapping.
struct Fields<'a> {
    loc: Loc,
    entries: Vec<(&'a Key, &'a Node)>,
}

impl<'a> Fields<'a> {
    fn get(&self, key: &str) -> Option<&'a Node> {
        self.entries
            .iter()
            .find(|(k, _)| k.value == key)
            .map(|(_, v)| *v)
    }
}

// ---------------------------------------------------------------------------
// Parameters.

/// One parameter given in a `params` mapping.
struct Setting {
    /// Dotted field as in [`crate::params::ParamProblem::field`].
    field: &'static str,
    /// Full field path in the config, e.g. `jobs[1].params.flow.dt`.
    path: String,
    loc: Loc,
    apply: Box<dyn Fn(&mut Params)>,
}

/// The parameters given in one `params` mapping (top level or one job).
#[derive(Default)]
struct ParamLayer {
    settings: Vec<Setting>,
}

impl ParamLayer {
    fn apply(&self, p: &mut Params) {
        for s in &self.settings {
            (s.apply)(p);
        }
    }
    fn find(&self, field: &str) -> Option<&Setting> {
        self.settings.iter().find(|s| s.field == field)
    }
}

/// Other fields whose value takes part in a field's rule, so a problem with a
/// field left at its default can point at the value that made it invalid.
fn related_fields(field: &str) -> &'static [&'static str] {
    match field {
        "grid.window" => &["grid.size"],
        "neighbors.k_max" => &["neighbors.k_min"],
        _ => &[],
    }
}

const PARAM_KEYS: &[&str] = &[
    "noise_sigma",
    "neighbors",
    "grid",
    "flow",
    "normals",
    "non_finite",
    "fusion",
    "registration",
];
const FUSION_KEYS: &[&str] = &["mode", "scale", "cutoff", "incidence"];
const NEIGHBOR_KEYS: &[&str] = &[
    "k_min",
    "k_max",
    "radius_sigmas",
    "thin_parts",
    "slabs",
    "adaptive_radius",
    "relief_kernel",
];
const GRID_KEYS: &[&str] = &["size", "window", "interpolation", "triangulation"];
const FLOW_KEYS: &[&str] = &[
    "beta",
    "dt",
    "iterations",
    "update",
    "consensus_heights",
    "own_height",
    "fidelity",
    "tol",
    "last_step",
    "direction",
    "twicing",
];
const NORMAL_KEYS: &[&str] = &[
    "method",
    "seed",
    "subsets",
    "subset_size",
    "threshold",
    "inliers_only",
    "crease_angle",
    "crease_snap",
    "crease_sharpen",
    "crease_filter_rounds",
    "crease_filter_smooth",
    "crease_filter_angle",
];

const TOP_KEYS: &[&str] = &["version", "params", "jobs"];
const JOB_KEYS: &[&str] = &[
    "name",
    "stanford_conf",
    "e57",
    "las",
    "scans",
    "denoise",
    "params",
    "output",
    "tiles",
];
const TILE_KEYS: &[&str] = &["size"];
const SCAN_KEYS: &[&str] = &[
    "path",
    "name",
    "matrix",
    "translation",
    "quaternion",
    "weight",
    "noise_sigma",
];
const OUTPUT_KEYS: &[&str] = &["merged", "per_scan_dir", "ascii", "poses", "e57", "las"];

// ---------------------------------------------------------------------------
// Jobs in the making.

/// A scan as far as it could be read; `None` fields had problems.
struct ScanDraft {
    name: Option<String>,
    path: Option<PathBuf>,
    pose: Option<Pose>,
    weight: Option<f64>,
    noise_sigma: Option<f64>,
    source: ScanSource,
    /// Where to point for problems about this scan's name.
    name_loc: Loc,
    /// Field path for problems about this scan's name.
    name_field: String,
    /// How to refer to this scan in messages, e.g. `scans[2]` or `bun.conf line 4`.
    label: String,
}

/// A `denoise` entry: a scan name or index, with its place.
enum Selector {
    Name(String),
    Index(i128),
}

/// A file a job would write.
struct OutputFile {
    path: PathBuf,
    field: String,
    loc: Loc,
    /// e.g. "the merged output" or "the per-scan output of scan `a`".
    what: String,
}

struct Checker {
    problems: Vec<ConfigProblem>,
    /// The config file as given (for messages).
    config_path: PathBuf,
    /// Absolute folder that relative paths resolve against.
    base: PathBuf,
    /// Outputs of all jobs so far, by normalised path, to catch two writers of one file.
    all_outputs: HashMap<PathBuf, String>,
}

impl Checker {
    fn new(config_path: &Path) -> Checker {
        let parent = config_path
            .parent()
            .filter(|p| !p.as_os_str().is_empty())
            .unwrap_or(Path::new("."));
        let base = std::path::absolute(parent).unwrap_or_else(|_| parent.to_path_buf());
        Checker {
            problems: Vec::new(),
            config_path: config_path.to_path_buf(),
            base,
            all_outputs: HashMap::new(),
        }
    }

    fn push(&mut self, loc: Loc, field: impl Into<String>, message: impl Into<String>) {
        self.problems.push(ConfigProblem {
            line: loc.line,
            column: loc.column,
            field: escape_controls(field.into()),
            message: escape_controls(message.into()),
        });
    }

    fn expected(&mut self, node: &Node, path: &str, what: &str) {
        let got = describe(&node.value);
        self.push(Loc::of(node), path, format!("expected {what}, got {got}"));
    }

    // -- generic readers ----------------------------------------------------

    /// Checks that `node` is a mapping with only `allowed` keys, each once.
    /// With `null_is_empty`, an empty value (`params:` with nothing under it)
    /// counts as an empty mapping.
    fn mapping<'a>(
        &mut self,
        node: &'a Node,
        path: &str,
        allowed: &[&str],
        null_is_empty: bool,
    ) -> Option<Fields<'a>> {
        let entries = match &node.value {
            Value::Map(entries) => entries,
            Value::Null if null_is_empty => {
                return Some(Fields {
                    loc: Loc::of(node),
                    entries: Vec::new(),
                })
            }
            _ => {
                self.expected(node, path, "a mapping");
                return None;
            }
        };
        let mut kept: Vec<(&'a Key, &'a Node)> = Vec::new();
        for (key, value) in entries {
            let name = key.value.as_str();
            let field = join(path, name);
            if !allowed.contains(&name) {
                let mut message = format!("unknown field `{name}`");
                if let Some(guess) = closest(name, allowed) {
                    message.push_str(&format!(" (did you mean `{guess}`?)"));
                }
                let list: Vec<String> = allowed.iter().map(|k| format!("`{k}`")).collect();
                message.push_str(&format!("; expected one of {}", list.join(", ")));
                self.push(Loc::of(key), field, message);
            } else if let Some((first, _)) = kept.iter().find(|(k, _)| k.value == name) {
                let first = Loc::of(first).describe();
                self.push(
                    Loc::of(key),
                    field,
                    format!("duplicate key `{name}` (first given at {first}); give each key once"),
                );
            } else {
                kept.push((key, value));
            }
        }
        Some(Fields {
            loc: Loc::of(node),
            entries: kept,
        })
    }

    fn require<'a>(&mut self, fields: &Fields<'a>, path: &str, key: &str) -> Option<&'a Node> {
        let node = fields.get(key);
        if node.is_none() {
            self.push(
                fields.loc,
                join(path, key),
                format!("missing required field `{key}`"),
            );
        }
        node
    }

    fn read_bool(&mut self, node: &Node, path: &str) -> Option<bool> {
        match &node.value {
            Value::Bool(b) => Some(*b),
            Value::Str(s) if is_yaml11_bool(s) => {
                self.push(
                    Loc::of(node),
                    path,
                    format!(
                        "expected `true` or `false`, got `{s}` (YAML 1.1 spellings such as yes/no/on/off are not booleans here)"
                    ),
                );
                None
            }
            _ => {
                self.expected(node, path, "`true` or `false`");
                None
            }
        }
    }

    fn read_f64(&mut self, node: &Node, path: &str) -> Option<f64> {
        match &node.value {
            Value::Int(i) => Some(*i as f64),
            Value::Float(f) => Some(*f),
            _ => {
                self.expected(node, path, "a number");
                None
            }
        }
    }

    fn read_uint(&mut self, node: &Node, path: &str, max: u128) -> Option<u128> {
        match &node.value {
            Value::Int(i) if *i >= 0 && (*i as u128) <= max => Some(*i as u128),
            Value::Int(i) if *i >= 0 => {
                self.push(
                    Loc::of(node),
                    path,
                    format!("expected a non-negative integer of at most {max}, got {i}"),
                );
                None
            }
            Value::Float(f) if f.fract() == 0.0 => {
                self.push(
                    Loc::of(node),
                    path,
                    format!("expected a non-negative integer, got the number {f}; write it without a decimal point or exponent"),
                );
                None
            }
            _ => {
                self.expected(node, path, "a non-negative integer");
                None
            }
        }
    }

    fn read_usize(&mut self, node: &Node, path: &str) -> Option<usize> {
        self.read_uint(node, path, usize::MAX as u128)
            .map(|v| v as usize)
    }

    fn read_u64(&mut self, node: &Node, path: &str) -> Option<u64> {
        self.read_uint(node, path, u64::MAX as u128)
            .map(|v| v as u64)
    }

    fn read_str<'a>(&mut self, node: &'a Node, path: &str, what: &str) -> Option<&'a str> {
        match &node.value {
            Value::Str(s) => Some(s),
            Value::Bool(_) | Value::Int(_) | Value::Float(_) => {
                let got = describe(&node.value);
                self.push(
                    Loc::of(node),
                    path,
                    format!("expected {what} (a string), got {got}; put it in quotes if it is meant as text"),
                );
                None
            }
            _ => {
                self.expected(node, path, &format!("{what} (a string)"));
                None
            }
        }
    }

    fn read_enum<T: Copy>(&mut self, node: &Node, path: &str, choices: &[(&str, T)]) -> Option<T> {
        if let Value::Str(s) = &node.value {
            if let Some((_, v)) = choices.iter().find(|(name, _)| name == s) {
                return Some(*v);
            }
        }
        let list: Vec<String> = choices.iter().map(|(n, _)| format!("`{n}`")).collect();
        self.expected(node, path, &format!("one of {}", list.join(", ")));
        None
    }

    /// A list of exactly `n` numbers.
    fn read_numbers(&mut self, node: &Node, path: &str, n: usize, what: &str) -> Option<Vec<f64>> {
        let Value::Seq(items) = &node.value else {
            self.expected(node, path, &format!("{what}: a list of {n} numbers"));
            return None;
        };
        if items.len() != n {
            self.push(
                Loc::of(node),
                path,
                format!(
                    "expected {what}: a list of {n} numbers, got {} number{}",
                    items.len(),
                    plural(items.len())
                ),
            );
            return None;
        }
        let mut out = Vec::with_capacity(n);
        let mut ok = true;
        for (i, item) in items.iter().enumerate() {
            match self.read_f64(item, &index(path, i)) {
                Some(v) => out.push(v),
                None => ok = false,
            }
        }
        ok.then_some(out)
    }

    /// A path string, resolved against the config's folder.
    fn read_path(&mut self, node: &Node, path: &str) -> Option<PathBuf> {
        let s = self.read_str(node, path, "a file path")?;
        if s.trim().is_empty() {
            self.push(
                Loc::of(node),
                path,
                "expected a file path, got an empty string",
            );
            return None;
        }
        if s.contains('\0') {
            self.push(
                Loc::of(node),
                path,
                "a path must not contain NUL characters",
            );
            return None;
        }
        if s == "~" || s.starts_with("~/") {
            self.push(
                Loc::of(node),
                path,
                format!("`{s}`: `~` is not expanded; write the full path or one relative to the config file's folder"),
            );
            return None;
        }
        Some(self.base.join(s))
    }

    /// A job or scan name: non-empty and safe as a file name.
    fn check_name(&mut self, name: &str, loc: Loc, path: &str, what: &str) -> bool {
        match file_name_problem(name) {
            None => true,
            Some(why) => {
                self.push(loc, path, format!("{what} `{name}` {why}"));
                false
            }
        }
    }

    // -- parameters ---------------------------------------------------------

    #[allow(clippy::too_many_arguments)]
    fn param<T: Copy + 'static>(
        &mut self,
        layer: &mut ParamLayer,
        section: &Fields,
        section_path: &str,
        key: &str,
        field: &'static str,
        read: fn(&mut Checker, &Node, &str) -> Option<T>,
        write: fn(&mut Params, T),
    ) {
        let Some(node) = section.get(key) else {
            return;
        };
        let path = join(section_path, key);
        if let Some(v) = read(self, node, &path) {
            layer.settings.push(Setting {
                field,
                path,
                loc: Loc::of(node),
                apply: Box::new(move |p| write(p, v)),
            });
        }
    }

    /// Reads a (partial) `params` mapping at `scope` (`params` or `jobs[i].params`).
    fn parse_params(&mut self, node: &Node, scope: &str) -> ParamLayer {
        let mut layer = ParamLayer::default();
        let Some(top) = self.mapping(node, scope, PARAM_KEYS, true) else {
            return layer;
        };
        self.param(
            &mut layer,
            &top,
            scope,
            "noise_sigma",
            "noise_sigma",
            read_noise,
            |p, v| p.noise_sigma = v,
        );
        self.param(
            &mut layer,
            &top,
            scope,
            "non_finite",
            "non_finite",
            read_non_finite,
            |p, v| p.non_finite = v,
        );
        self.param(
            &mut layer,
            &top,
            scope,
            "registration",
            "registration",
            read_registration,
            |p, v| p.registration = v,
        );
        if let Some(n) = top.get("fusion") {
            let path = join(scope, "fusion");
            if let Some(s) = self.mapping(n, &path, FUSION_KEYS, true) {
                let l = &mut layer;
                self.param(
                    l,
                    &s,
                    &path,
                    "mode",
                    "fusion.mode",
                    read_fusion_mode,
                    |p, v| p.fusion.mode = v,
                );
                self.param(
                    l,
                    &s,
                    &path,
                    "scale",
                    "fusion.scale",
                    read_disagreement,
                    |p, v| p.fusion.scale = v,
                );
                self.param(
                    l,
                    &s,
                    &path,
                    "cutoff",
                    "fusion.cutoff",
                    Checker::read_f64,
                    |p, v| p.fusion.cutoff = v,
                );
                self.param(
                    l,
                    &s,
                    &path,
                    "incidence",
                    "fusion.incidence",
                    Checker::read_bool,
                    |p, v| p.fusion.incidence = v,
                );
            }
        }
        if let Some(n) = top.get("neighbors") {
            let path = join(scope, "neighbors");
            if let Some(s) = self.mapping(n, &path, NEIGHBOR_KEYS, true) {
                let l = &mut layer;
                self.param(
                    l,
                    &s,
                    &path,
                    "k_min",
                    "neighbors.k_min",
                    Checker::read_usize,
                    |p, v| p.neighbors.k_min = v,
                );
                self.param(
                    l,
                    &s,
                    &path,
                    "k_max",
                    "neighbors.k_max",
                    Checker::read_usize,
                    |p, v| p.neighbors.k_max = v,
                );
                self.param(
                    l,
                    &s,
                    &path,
                    "radius_sigmas",
                    "neighbors.radius_sigmas",
                    Checker::read_f64,
                    |p, v| p.neighbors.radius_sigmas = v,
                );
                self.param(
                    l,
                    &s,
                    &path,
                    "thin_parts",
                    "neighbors.thin_parts",
                    read_thin_parts,
                    |p, v| p.neighbors.thin_parts = v,
                );
                self.param(
                    l,
                    &s,
                    &path,
                    "slabs",
                    "neighbors.slabs",
                    Checker::read_bool,
                    |p, v| p.neighbors.slabs = v,
                );
                self.param(
                    l,
                    &s,
                    &path,
                    "adaptive_radius",
                    "neighbors.adaptive_radius",
                    read_adaptive_radius,
                    |p, v| p.neighbors.adaptive_radius = v,
                );
                self.param(
                    l,
                    &s,
                    &path,
                    "relief_kernel",
                    "neighbors.relief_kernel",
                    Checker::read_f64,
                    |p, v| p.neighbors.relief_kernel = v,
                );
            }
        }
        if let Some(n) = top.get("grid") {
            let path = join(scope, "grid");
            if let Some(s) = self.mapping(n, &path, GRID_KEYS, true) {
                let l = &mut layer;
                self.param(
                    l,
                    &s,
                    &path,
                    "size",
                    "grid.size",
                    Checker::read_usize,
                    |p, v| p.grid.size = v,
                );
                self.param(
                    l,
                    &s,
                    &path,
                    "window",
                    "grid.window",
                    Checker::read_usize,
                    |p, v| p.grid.window = v,
                );
                self.param(
                    l,
                    &s,
                    &path,
                    "interpolation",
                    "grid.interpolation",
                    read_interpolation,
                    |p, v| p.grid.interpolation = v,
                );
                self.param(
                    l,
                    &s,
                    &path,
                    "triangulation",
                    "grid.triangulation",
                    read_triangulation,
                    |p, v| p.grid.triangulation = v,
                );
            }
        }
        if let Some(n) = top.get("flow") {
            let path = join(scope, "flow");
            if let Some(s) = self.mapping(n, &path, FLOW_KEYS, true) {
                let l = &mut layer;
                self.param(
                    l,
                    &s,
                    &path,
                    "beta",
                    "flow.beta",
                    Checker::read_f64,
                    |p, v| p.flow.beta = v,
                );
                self.param(l, &s, &path, "dt", "flow.dt", Checker::read_f64, |p, v| {
                    p.flow.dt = v
                });
                self.param(
                    l,
                    &s,
                    &path,
                    "iterations",
                    "flow.iterations",
                    Checker::read_usize,
                    |p, v| p.flow.iterations = v,
                );
                self.param(
                    l,
                    &s,
                    &path,
                    "update",
                    "flow.update",
                    read_update,
                    |p, v| p.flow.update = v,
                );
                self.param(
                    l,
                    &s,
                    &path,
                    "consensus_heights",
                    "flow.consensus_heights",
                    read_consensus_heights,
                    |p, v| p.flow.consensus_heights = v,
                );
                self.param(
                    l,
                    &s,
                    &path,
                    "own_height",
                    "flow.own_height",
                    read_own_height,
                    |p, v| p.flow.own_height = v,
                );
                self.param(
                    l,
                    &s,
                    &path,
                    "fidelity",
                    "flow.fidelity",
                    Checker::read_f64,
                    |p, v| p.flow.fidelity = v,
                );
                self.param(
                    l,
                    &s,
                    &path,
                    "tol",
                    "flow.tol",
                    Checker::read_f64,
                    |p, v| p.flow.tol = v,
                );
                self.param(
                    l,
                    &s,
                    &path,
                    "last_step",
                    "flow.last_step",
                    read_last_step,
                    |p, v| p.flow.last_step = v,
                );
                self.param(
                    l,
                    &s,
                    &path,
                    "twicing",
                    "flow.twicing",
                    read_twicing,
                    |p, v| p.flow.twicing = v,
                );
                self.param(
                    l,
                    &s,
                    &path,
                    "direction",
                    "flow.direction",
                    read_direction,
                    |p, v| p.flow.direction = v,
                );
            }
        }
        if let Some(n) = top.get("normals") {
            let path = join(scope, "normals");
            if let Some(s) = self.mapping(n, &path, NORMAL_KEYS, true) {
                let l = &mut layer;
                self.param(
                    l,
                    &s,
                    &path,
                    "method",
                    "normals.method",
                    read_normal_method,
                    |p, v| p.normals.method = v,
                );
                self.param(
                    l,
                    &s,
                    &path,
                    "seed",
                    "normals.seed",
                    Checker::read_u64,
                    |p, v| p.normals.seed = v,
                );
                self.param(
                    l,
                    &s,
                    &path,
                    "subsets",
                    "normals.subsets",
                    Checker::read_usize,
                    |p, v| p.normals.subsets = v,
                );
                self.param(
                    l,
                    &s,
                    &path,
                    "subset_size",
                    "normals.subset_size",
                    Checker::read_usize,
                    |p, v| p.normals.subset_size = v,
                );
                self.param(
                    l,
                    &s,
                    &path,
                    "threshold",
                    "normals.threshold",
                    Checker::read_f64,
                    |p, v| p.normals.threshold = v,
                );
                self.param(
                    l,
                    &s,
                    &path,
                    "inliers_only",
                    "normals.inliers_only",
                    Checker::read_bool,
                    |p, v| p.normals.inliers_only = v,
                );
                self.param(
                    l,
                    &s,
                    &path,
                    "crease_angle",
                    "normals.crease_angle",
                    Checker::read_f64,
                    |p, v| p.normals.crease_angle = v,
                );
                self.param(
                    l,
                    &s,
                    &path,
                    "crease_snap",
                    "normals.crease_snap",
                    read_crease_snap,
                    |p, v| p.normals.crease_snap = v,
                );
                self.param(
                    l,
                    &s,
                    &path,
                    "crease_sharpen",
                    "normals.crease_sharpen",
                    read_crease_sharpen,
                    |p, v| p.normals.crease_sharpen = v,
                );
                self.param(
                    l,
                    &s,
                    &path,
                    "crease_filter_rounds",
                    "normals.crease_filter_rounds",
                    Checker::read_usize,
                    |p, v| p.normals.crease_filter_rounds = v,
                );
                self.param(
                    l,
                    &s,
                    &path,
                    "crease_filter_smooth",
                    "normals.crease_filter_smooth",
                    Checker::read_usize,
                    |p, v| p.normals.crease_filter_smooth = v,
                );
                self.param(
                    l,
                    &s,
                    &path,
                    "crease_filter_angle",
                    "normals.crease_filter_angle",
                    Checker::read_f64,
                    |p, v| p.normals.crease_filter_angle = v,
                );
            }
        }
        layer
    }

    /// Merges defaults ← `top` ← `job`, checks the result with
    /// [`Params::problems`], and reports each problem where the value was set.
    /// `scope` is the job's `jobs[i].params` (or `params` without jobs).
    fn merge_params(
        &mut self,
        top: &ParamLayer,
        job: &ParamLayer,
        scope: &str,
        job_loc: Loc,
        job_name: Option<&str>,
    ) -> Params {
        let mut params = Params::default();
        top.apply(&mut params);
        job.apply(&mut params);
        for problem in params.problems() {
            let field = problem.field;
            let chain = std::iter::once(field).chain(related_fields(field).iter().copied());
            let job_involved = chain.clone().any(|f| job.find(f).is_some());
            let found = chain
                .clone()
                .find_map(|f| job.find(f).or_else(|| top.find(f)).map(|s| (s, f == field)));
            let expected = &problem.expected;
            match found {
                Some((s, true)) => {
                    let mut message = format!("expected {expected}");
                    if s.path.starts_with("params.") && job_involved {
                        if let Some(name) = job_name {
                            message.push_str(&format!(" (with the parameters of job `{name}`)"));
                        }
                    }
                    self.push(s.loc, s.path.clone(), message);
                }
                Some((s, false)) => {
                    let mut message = format!(
                        "expected {expected} ({field} is not set, so it keeps its default; set it or change {})",
                        s.path
                    );
                    if s.path.starts_with("params.") && job_involved {
                        if let Some(name) = job_name {
                            message.push_str(&format!(" (in job `{name}`)"));
                        }
                    }
                    self.push(s.loc, join(scope, field), message);
                }
                None => {
                    self.push(
                        job_loc,
                        join(scope, field),
                        format!("expected {expected} (default value)"),
                    );
                }
            }
        }
        params
    }

    // -- document -----------------------------------------------------------

    fn check_document(&mut self, root: &Node) -> Vec<JobSpec> {
        if let Value::Null = root.value {
            self.push(
                Loc::of(root),
                "",
                "the config is empty; expected a mapping with `version: 1` and `jobs`",
            );
            return Vec::new();
        }
        let Some(top) = self.mapping(root, "", TOP_KEYS, false) else {
            return Vec::new();
        };
        match top.get("version") {
            None => self.push(
                top.loc,
                "version",
                format!(
                    "missing required field `version`; add `version: {CONFIG_VERSION}` at the top"
                ),
            ),
            Some(n) => match n.value {
                Value::Int(v) if v == i128::from(CONFIG_VERSION) => {}
                Value::Int(v) => {
                    // A different schema: further checks would only add noise.
                    self.push(
                        Loc::of(n),
                        "version",
                        format!("unsupported config version {v}; this beltrami reads version {CONFIG_VERSION}"),
                    );
                    return Vec::new();
                }
                _ => self.expected(n, "version", &format!("the integer {CONFIG_VERSION}")),
            },
        }
        let top_params = match top.get("params") {
            Some(n) => self.parse_params(n, "params"),
            None => ParamLayer::default(),
        };
        let Some(jobs_node) = self.require(&top, "", "jobs") else {
            self.merge_params(&top_params, &ParamLayer::default(), "params", top.loc, None);
            return Vec::new();
        };
        let items = match &jobs_node.value {
            Value::Seq(items) if !items.is_empty() => items,
            Value::Seq(_) => {
                self.push(
                    Loc::of(jobs_node),
                    "jobs",
                    "expected at least one job, got an empty list",
                );
                self.merge_params(&top_params, &ParamLayer::default(), "params", top.loc, None);
                return Vec::new();
            }
            _ => {
                self.expected(jobs_node, "jobs", "a list of jobs");
                self.merge_params(&top_params, &ParamLayer::default(), "params", top.loc, None);
                return Vec::new();
            }
        };
        let mut names: HashMap<String, Loc> = HashMap::new();
        let mut jobs = Vec::new();
        for (i, item) in items.iter().enumerate() {
            if let Some(job) = self.check_job(item, i, &top_params, &mut names) {
                jobs.push(job);
            }
        }
        jobs
    }

    fn check_job(
        &mut self,
        node: &Node,
        i: usize,
        top_params: &ParamLayer,
        names: &mut HashMap<String, Loc>,
    ) -> Option<JobSpec> {
        let path = index("jobs", i);
        let before = self.problems.len();
        let fields = self.mapping(node, &path, JOB_KEYS, false)?;
        let job_loc = fields.loc;

        // name
        let mut name = None;
        if let Some(n) = self.require(&fields, &path, "name") {
            let field = join(&path, "name");
            if let Some(s) = self.read_str(n, &field, "a job name") {
                if self.check_name(s, Loc::of(n), &field, "job name") {
                    if let Some(first) = names.get(s) {
                        let first = first.describe();
                        self.push(
                            Loc::of(n),
                            field,
                            format!("duplicate job name `{s}` (first used at {first}); job names must be unique"),
                        );
                    } else {
                        names.insert(s.to_string(), Loc::of(n));
                    }
                    name = Some(s.to_string());
                }
            }
        }

        // scans
        let mut drafts: Vec<ScanDraft> = Vec::new();
        let mut inputs: Vec<(PathBuf, String)> = Vec::new();
        let mut scans_known = true;
        let mut notes = Vec::new();
        let conf_node = fields.get("stanford_conf");
        if let Some(n) = conf_node {
            let field = join(&path, "stanford_conf");
            match self.read_path(n, &field) {
                Some(conf_path) => {
                    inputs.push((
                        conf_path.clone(),
                        format!(
                            "the stanford_conf file ({})",
                            normalize(&conf_path).display()
                        ),
                    ));
                    if !self.read_stanford(&conf_path, n, &field, &mut drafts, &mut notes) {
                        scans_known = false;
                    }
                }
                None => scans_known = false,
            }
        }
        let container = ["e57", "las"]
            .into_iter()
            .find_map(|k| fields.get(k).map(|n| (k, n)));
        if let Some((key, n)) = container {
            if let Some(other) = ["stanford_conf", "e57", "las"]
                .into_iter()
                .find(|&k| k != key && fields.get(k).is_some())
            {
                self.push(
                    Loc::of(n),
                    join(&path, key),
                    format!("give one of `{key}` and `{other}`: a job's scans come from one E57 file, one LAS/LAZ file or a Stanford .conf (with `scans:` entries for PLY files)"),
                );
                scans_known = false;
            } else {
                let field = join(&path, key);
                match self.read_path(n, &field) {
                    Some(file) => {
                        inputs.push((
                            file.clone(),
                            format!("the {key} file ({})", normalize(&file).display()),
                        ));
                        let wanted = match fields.get("scans") {
                            Some(s) => self.read_selection(s, &join(&path, "scans")),
                            None => Some(Vec::new()),
                        };
                        match wanted {
                            Some(wanted) => {
                                if !self.read_container(key, &file, n, &field, &wanted, &mut drafts)
                                {
                                    scans_known = false;
                                }
                            }
                            None => scans_known = false,
                        }
                    }
                    None => scans_known = false,
                }
            }
        } else if let Some(n) = fields.get("scans") {
            let field = join(&path, "scans");
            match &n.value {
                Value::Seq(items) => {
                    for (k, item) in items.iter().enumerate() {
                        drafts.push(self.parse_scan(item, &index(&field, k)));
                    }
                }
                _ => {
                    self.expected(n, &field, "a list of scans");
                    scans_known = false;
                }
            }
        }
        if drafts.is_empty() && scans_known {
            let what = if conf_node.is_some() {
                "the stanford_conf file lists no `bmesh` scans and there is no `scans:` list"
            } else {
                "a job needs at least one scan: give `stanford_conf`, a non-empty `scans:` list, or both, or `e57:` or `las:`"
            };
            let loc = conf_node.map(Loc::of).unwrap_or(job_loc);
            let field = if conf_node.is_some() {
                join(&path, "stanford_conf")
            } else {
                join(&path, "scans")
            };
            self.push(loc, field, what);
        }
        // Scan names: valid and unique within the job.
        let mut scan_names: HashMap<String, usize> = HashMap::new();
        for k in 0..drafts.len() {
            let Some(scan_name) = drafts[k].name.clone() else {
                continue;
            };
            if let Some(&first) = scan_names.get(&scan_name) {
                let (loc, field, label) = (
                    drafts[k].name_loc,
                    drafts[k].name_field.clone(),
                    drafts[k].label.clone(),
                );
                let first_label = drafts[first].label.clone();
                self.push(
                    loc,
                    field,
                    format!(
                        "duplicate scan name `{scan_name}` ({label} and {first_label}); scan names must be unique within a job — give one of them a different `name`"
                    ),
                );
            } else {
                scan_names.insert(scan_name, k);
            }
        }
        for d in &drafts {
            if let Some(p) = &d.path {
                let what = match &d.name {
                    Some(n) => format!("input scan `{n}` ({})", normalize(p).display()),
                    None => format!("input {} ({})", d.label, normalize(p).display()),
                };
                inputs.push((p.clone(), what));
            }
        }
        if let Some(file) = self.config_path.file_name() {
            inputs.push((self.base.join(file), "the config file itself".to_string()));
        }

        // denoise
        let targets = self.check_denoise(
            fields.get("denoise"),
            &join(&path, "denoise"),
            &drafts,
            &scan_names,
            scans_known,
        );

        // params
        let job_layer = match fields.get("params") {
            Some(n) => self.parse_params(n, &join(&path, "params")),
            None => ParamLayer::default(),
        };
        let params = self.merge_params(
            top_params,
            &job_layer,
            &join(&path, "params"),
            job_loc,
            name.as_deref(),
        );

        // output
        let output = match self.require(&fields, &path, "output") {
            Some(n) => {
                let target_names: Vec<&str> = targets
                    .iter()
                    .flatten()
                    .filter_map(|&k| drafts.get(k).and_then(|d| d.name.as_deref()))
                    .collect();
                self.check_output(n, &join(&path, "output"), &inputs, &target_names)
            }
            None => None,
        };

        // tiles
        let tiles = match fields.get("tiles") {
            Some(n) => self.check_tiles(n, &join(&path, "tiles"), &params),
            None => Some(None),
        };

        if self.problems.len() > before {
            return None;
        }
        let scans = drafts
            .into_iter()
            .map(|d| {
                Some(ScanSpec {
                    name: d.name?,
                    path: d.path?,
                    pose: d.pose?,
                    weight: d.weight,
                    noise_sigma: d.noise_sigma,
                    source: d.source,
                })
            })
            .collect::<Option<Vec<_>>>()?;
        Some(JobSpec {
            name: name?,
            scans,
            targets: targets?,
            output: output?,
            params,
            notes,
            tiles: tiles?,
        })
    }

    /// A job's `tiles:` mapping: `size` positive and finite; refused with `flow.tol > 0`,
    /// whose early stop compares the largest move of the whole job (a tile sees only its
    /// own). `None` when there were problems.
    fn check_tiles(
        &mut self,
        node: &Node,
        path: &str,
        params: &Params,
    ) -> Option<Option<TileSpec>> {
        let fields = self.mapping(node, path, TILE_KEYS, false)?;
        let n = self.require(&fields, path, "size")?;
        let field = join(path, "size");
        let size = self.read_f64(n, &field)?;
        if !(size.is_finite() && size > 0.0) {
            self.push(
                Loc::of(n),
                field,
                format!("expected a positive finite length in world units, got {size}"),
            );
            return None;
        }
        if params.flow.tol > 0.0 {
            self.push(
                Loc::of(node),
                path,
                format!(
                    "a tiled job cannot stop early: flow.tol is {} but the early stop compares the largest move of the whole job, which no tile sees; set flow.tol: 0 or remove tiles",
                    params.flow.tol
                ),
            );
            return None;
        }
        Some(Some(TileSpec { size }))
    }

    /// Reads a `stanford_conf` file into `drafts`, its skipped support meshes into `notes`;
    /// false when it could not be read.
    fn read_stanford(
        &mut self,
        conf_path: &Path,
        node: &Node,
        field: &str,
        drafts: &mut Vec<ScanDraft>,
        notes: &mut Vec<String>,
    ) -> bool {
        let entries = match conf::read_conf_file(conf_path) {
            Ok(conf) => {
                for m in &conf.skipped {
                    notes.push(format!(
                        "{}:{}: skipped `mesh {}` (a support mesh, not a scan)",
                        conf_path.display(),
                        m.line,
                        m.name
                    ));
                }
                conf.entries
            }
            Err(ConfError::Io { path, source }) => {
                self.push(
                    Loc::of(node),
                    field,
                    format!(
                        "cannot read the Stanford .conf file {}: {source}",
                        path.display()
                    ),
                );
                return false;
            }
            Err(ConfError::Syntax {
                path,
                line,
                message,
            }) => {
                self.push(
                    Loc::of(node),
                    field,
                    format!("{}:{line}: {message}", path.display()),
                );
                return false;
            }
        };
        let conf_dir = conf_path.parent().unwrap_or(Path::new("."));
        let conf_name = conf_path
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        for e in entries {
            let label = format!("{conf_name} line {}", e.line);
            let path = conf_dir.join(&e.file);
            let stem = Path::new(&e.file)
                .file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_default();
            let name = match file_name_problem(&stem) {
                None => Some(stem),
                Some(why) => {
                    self.push(
                        Loc::of(node),
                        field,
                        format!(
                            "{}:{}: the scan name `{stem}` taken from `{}` {why}; list the scan under `scans:` with a `name` instead",
                            conf_path.display(),
                            e.line,
                            e.file
                        ),
                    );
                    None
                }
            };
            drafts.push(ScanDraft {
                name,
                path: Some(path),
                pose: Some(e.pose),
                weight: None,
                noise_sigma: None,
                source: ScanSource::Ply,
                name_loc: Loc::of(node),
                name_field: field.to_string(),
                label,
            });
        }
        true
    }

    /// `scans:` of a job with `e57:` or `las:`: names or 0-based indices.
    fn read_selection(&mut self, node: &Node, path: &str) -> Option<Vec<String>> {
        let Value::Seq(items) = &node.value else {
            self.expected(
                node,
                path,
                "a list of the file's scan names or 0-based indices (with `e57:` or `las:`)",
            );
            return None;
        };
        let mut out = Vec::new();
        let mut ok = true;
        for (k, item) in items.iter().enumerate() {
            match &item.value {
                Value::Str(s) => out.push(s.clone()),
                Value::Int(i) if *i >= 0 => out.push(i.to_string()),
                _ => {
                    self.expected(item, &index(path, k), "a scan name or a 0-based index");
                    ok = false;
                }
            }
        }
        ok.then_some(out)
    }

    /// The scans of an `e57:` or `las:` file, as selected by `wanted`; false when the file
    /// could not be read or a selection matched nothing.
    fn read_container(
        &mut self,
        key: &str,
        file: &Path,
        node: &Node,
        field: &str,
        wanted: &[String],
        drafts: &mut Vec<ScanDraft>,
    ) -> bool {
        let listed = if key == "e57" {
            container_e57(file, wanted)
        } else {
            container_las(file, wanted)
        };
        match listed {
            Ok(scans) => {
                for (name, pose, source) in scans {
                    let label = format!("{key} scan `{name}`");
                    drafts.push(ScanDraft {
                        name: Some(name),
                        path: Some(file.to_path_buf()),
                        pose: Some(pose),
                        weight: None,
                        noise_sigma: None,
                        source,
                        name_loc: Loc::of(node),
                        name_field: field.to_string(),
                        label,
                    });
                }
                true
            }
            Err(message) => {
                self.push(Loc::of(node), field, message);
                false
            }
        }
    }

    fn parse_scan(&mut self, node: &Node, path: &str) -> ScanDraft {
        let mut draft = ScanDraft {
            name: None,
            path: None,
            pose: None,
            weight: None,
            noise_sigma: None,
            source: ScanSource::Ply,
            name_loc: Loc::of(node),
            name_field: join(path, "name"),
            label: path.rsplit('.').next().unwrap_or(path).to_string(),
        };
        let Some(fields) = self.mapping(node, path, SCAN_KEYS, false) else {
            return draft;
        };
        // path and name
        if let Some(n) = self.require(&fields, path, "path") {
            let field = join(path, "path");
            if let Some(p) = self.read_path(n, &field) {
                if fields.get("name").is_none() {
                    draft.name_loc = Loc::of(n);
                    draft.name_field = field.clone();
                    let stem = p
                        .file_stem()
                        .map(|s| s.to_string_lossy().into_owned())
                        .unwrap_or_default();
                    match file_name_problem(&stem) {
                        None => draft.name = Some(stem),
                        Some(why) => self.push(
                            Loc::of(n),
                            field.clone(),
                            format!("the scan name `{stem}` taken from the file name {why}; give the scan a `name`"),
                        ),
                    }
                }
                if has_extension(&p, "e57") {
                    self.push(
                        Loc::of(n),
                        field,
                        "an E57 file holds its scans with their poses: name it with the job's `e57:` key (and pick scans with `scans: [names or indices]`) instead of a `scans:` entry",
                    );
                } else if crate::io::las::is_las_path(&p) {
                    draft.source = ScanSource::Las {
                        point_source_id: None,
                    };
                }
                draft.path = Some(p);
            }
        }
        if let Some(n) = fields.get("name") {
            let field = join(path, "name");
            draft.name_loc = Loc::of(n);
            if let Some(s) = self.read_str(n, &field, "a scan name") {
                if self.check_name(s, Loc::of(n), &field, "scan name") {
                    draft.name = Some(s.to_string());
                }
            }
        }
        // weight
        if let Some(n) = fields.get("weight") {
            let field = join(path, "weight");
            if let Some(w) = self.read_f64(n, &field) {
                if w.is_finite() && w > 0.0 {
                    draft.weight = Some(w);
                } else {
                    self.push(
                        Loc::of(n),
                        field,
                        format!("expected a positive finite number, got {w}"),
                    );
                }
            }
        }
        if let Some(n) = fields.get("noise_sigma") {
            let field = join(path, "noise_sigma");
            if let Some(v) = self.read_f64(n, &field) {
                if v.is_finite() && v > 0.0 {
                    draft.noise_sigma = Some(v);
                } else {
                    self.push(
                        Loc::of(n),
                        field,
                        format!("expected a positive number of world units, got {v}"),
                    );
                }
            }
        }
        draft.pose = self.parse_pose(&fields, path);
        draft
    }

    /// The pose of one `scans:` entry: `matrix`, `translation` + `quaternion`, or identity.
    fn parse_pose(&mut self, fields: &Fields, path: &str) -> Option<Pose> {
        let matrix = fields.get("matrix");
        let translation = fields.get("translation");
        let quaternion = fields.get("quaternion");
        match (matrix, translation, quaternion) {
            (None, None, None) => Some(Pose::identity()),
            (Some(m), t, q) if t.is_some() || q.is_some() => {
                let other = if t.is_some() {
                    "translation"
                } else {
                    "quaternion"
                };
                self.push(
                    Loc::of(m),
                    join(path, "matrix"),
                    format!("give the pose either as `matrix` or as `translation` + `quaternion`, not both (`{other}` is also given)"),
                );
                None
            }
            (Some(m), _, _) => {
                let field = join(path, "matrix");
                let values = self.read_numbers(m, &field, 16, "a row-major 4x4 matrix")?;
                let mut a = [0.0; 16];
                a.copy_from_slice(&values);
                match Pose::from_row_major(&a) {
                    Ok(pose) => Some(pose),
                    Err(e) => {
                        self.push(Loc::of(m), field, format!("invalid pose: {e}"));
                        None
                    }
                }
            }
            (None, Some(t), None) => {
                self.push(
                    Loc::of(t),
                    join(path, "translation"),
                    "`translation` needs a `quaternion` too (x, y, z, w); for a pure translation write `quaternion: [0, 0, 0, 1]`",
                );
                None
            }
            (None, None, Some(q)) => {
                self.push(
                    Loc::of(q),
                    join(path, "quaternion"),
                    "`quaternion` needs a `translation` too; for a pure rotation write `translation: [0, 0, 0]`",
                );
                None
            }
            (None, Some(t), Some(q)) => {
                let t_field = join(path, "translation");
                let q_field = join(path, "quaternion");
                let tv = self.read_numbers(t, &t_field, 3, "a translation [x, y, z]");
                let qv = self.read_numbers(q, &q_field, 4, "a quaternion [x, y, z, w]");
                match (tv, qv) {
                    (Some(tv), Some(qv)) => {
                        match Pose::from_translation_quaternion(
                            [tv[0], tv[1], tv[2]],
                            [qv[0], qv[1], qv[2], qv[3]],
                        ) {
                            Ok(pose) => Some(pose),
                            Err(e) => {
                                self.push(Loc::of(q), q_field, format!("invalid pose: {e}"));
                                None
                            }
                        }
                    }
                    _ => None,
                }
            }
        }
    }

    /// Returns the sorted target indices, or `None` on problems.
    fn check_denoise(
        &mut self,
        node: Option<&Node>,
        path: &str,
        drafts: &[ScanDraft],
        names: &HashMap<String, usize>,
        scans_known: bool,
    ) -> Option<Vec<usize>> {
        let all = || (0..drafts.len()).collect::<Vec<_>>();
        let Some(node) = node else {
            return Some(all());
        };
        let items = match &node.value {
            Value::Str(s) if s == "all" => return Some(all()),
            Value::Seq(items) if !items.is_empty() => items,
            Value::Seq(_) => {
                self.push(
                    Loc::of(node),
                    path,
                    "expected `all` or a non-empty list of scan names or indices, got an empty list",
                );
                return None;
            }
            _ => {
                self.expected(
                    node,
                    path,
                    "`all` or a list of scan names or 0-based indices",
                );
                return None;
            }
        };
        let mut selectors = Vec::new();
        for (k, item) in items.iter().enumerate() {
            let field = index(path, k);
            match &item.value {
                Value::Str(s) => selectors.push((Selector::Name(s.clone()), item, field)),
                Value::Int(i) => selectors.push((Selector::Index(*i), item, field)),
                _ => self.expected(
                    item,
                    &field,
                    "a scan name (string) or a 0-based index (integer)",
                ),
            }
        }
        if !scans_known {
            // The scan list is incomplete, so names and indices cannot be checked.
            return None;
        }
        let mut seen: HashMap<usize, String> = HashMap::new();
        let mut ok = selectors.len() == items.len();
        // The first scan names and their list, for messages on unknown names (made once).
        let mut known: Option<(Vec<&str>, String)> = None;
        for (selector, item, field) in selectors {
            let (k, spelled) = match selector {
                Selector::Name(s) => match names.get(&s) {
                    Some(&k) => (k, format!("`{s}`")),
                    None => {
                        let (known, list) = known.get_or_insert_with(|| {
                            let mut known: Vec<&str> = drafts
                                .iter()
                                .filter_map(|d| d.name.as_deref())
                                .take(13)
                                .collect();
                            let more = known.len() > 12;
                            known.truncate(12);
                            let mut list = known
                                .iter()
                                .map(|n| format!("`{n}`"))
                                .collect::<Vec<_>>()
                                .join(", ");
                            if more {
                                list.push_str(", …");
                            }
                            (known, list)
                        });
                        let hint = closest(&s, known)
                            .map(|g| format!(" (did you mean `{g}`?)"))
                            .unwrap_or_default();
                        self.push(
                            Loc::of(item),
                            field,
                            format!("unknown scan name `{s}`{hint}; this job's scans are {list}"),
                        );
                        ok = false;
                        continue;
                    }
                },
                Selector::Index(i) => {
                    let n = drafts.len();
                    match usize::try_from(i).ok().filter(|&k| k < n) {
                        Some(k) => (k, format!("index {i}")),
                        None => {
                            self.push(
                                Loc::of(item),
                                field,
                                format!(
                                    "scan index {i} is out of range; this job has {n} scan{} (indices 0 to {})",
                                    plural(n),
                                    n.saturating_sub(1)
                                ),
                            );
                            ok = false;
                            continue;
                        }
                    }
                }
            };
            if let Some(first) = seen.get(&k) {
                let scan = drafts[k]
                    .name
                    .as_deref()
                    .map(|n| format!("scan `{n}`"))
                    .unwrap_or_else(|| format!("scan {k}"));
                self.push(
                    Loc::of(item),
                    field,
                    format!("{scan} is listed twice ({first} and {spelled})"),
                );
                ok = false;
            } else {
                seen.insert(k, spelled);
            }
        }
        if !ok {
            return None;
        }
        let mut targets: Vec<usize> = seen.into_keys().collect();
        targets.sort_unstable();
        Some(targets)
    }

    fn check_output(
        &mut self,
        node: &Node,
        path: &str,
        inputs: &[(PathBuf, String)],
        target_names: &[&str],
    ) -> Option<OutputSpec> {
        let fields = self.mapping(node, path, OUTPUT_KEYS, false)?;
        let before = self.problems.len();
        let mut files: Vec<OutputFile> = Vec::new();
        let mut spec = OutputSpec {
            merged: None,
            per_scan_dir: None,
            ascii: false,
            poses: None,
            e57: None,
            las: None,
        };
        for key in ["e57", "las"] {
            let Some(n) = fields.get(key) else {
                continue;
            };
            let field = join(path, key);
            let Some(p) = self.read_path(n, &field) else {
                continue;
            };
            let ok = if key == "e57" {
                has_extension(&p, "e57")
            } else {
                crate::io::las::is_las_path(&p)
            };
            if !ok {
                self.push(
                    Loc::of(n),
                    field.clone(),
                    if key == "e57" {
                        "expected a file name ending in `.e57`"
                    } else {
                        "expected a file name ending in `.las` or `.laz` (`.laz` is compressed)"
                    },
                );
                continue;
            }
            files.push(OutputFile {
                path: p.clone(),
                field,
                loc: Loc::of(n),
                what: format!("the {key} output"),
            });
            if key == "e57" {
                spec.e57 = Some(p);
            } else {
                spec.las = Some(p);
            }
        }
        if let Some(n) = fields.get("merged") {
            let field = join(path, "merged");
            if let Some(p) = self.read_path(n, &field) {
                files.push(OutputFile {
                    path: p.clone(),
                    field,
                    loc: Loc::of(n),
                    what: "the merged output".to_string(),
                });
                spec.merged = Some(p);
            }
        }
        if let Some(n) = fields.get("per_scan_dir") {
            let field = join(path, "per_scan_dir");
            if let Some(p) = self.read_path(n, &field) {
                spec.per_scan_dir = Some(p);
                for (k, name) in target_names.iter().enumerate() {
                    if target_names[..k].contains(name) {
                        // A repeated scan name, reported with the scans.
                        continue;
                    }
                    if let Some(file) = spec.per_scan_path(name) {
                        files.push(OutputFile {
                            path: file,
                            field: field.clone(),
                            loc: Loc::of(n),
                            what: format!("the per-scan output of scan `{name}`"),
                        });
                    }
                }
            }
        }
        if let Some(n) = fields.get("ascii") {
            if let Some(b) = self.read_bool(n, &join(path, "ascii")) {
                spec.ascii = b;
            }
        }
        if let Some(n) = fields.get("poses") {
            let field = join(path, "poses");
            if let Some(p) = self.read_path(n, &field) {
                files.push(OutputFile {
                    path: p.clone(),
                    field,
                    loc: Loc::of(n),
                    what: "the poses config".to_string(),
                });
                spec.poses = Some(p);
            }
        }
        if ["merged", "per_scan_dir", "poses", "e57", "las"]
            .iter()
            .all(|k| fields.get(k).is_none())
        {
            self.push(
                fields.loc,
                path,
                "give at least one of `merged` (one world-frame PLY), `per_scan_dir` (one PLY per scan), `poses` (the scans with their refined poses, as a config), `e57` (one E57 file) and `las` (one LAS/LAZ file)",
            );
        }

        // No output may overwrite an input, and no file may be written twice.
        let input_keys: Vec<(PathBuf, Option<PathBuf>, &str)> = inputs
            .iter()
            .map(|(p, what)| (normalize(p), canonical(p), what.as_str()))
            .collect();
        let mut this_job: HashMap<PathBuf, String> = HashMap::new();
        for f in &files {
            let lexical = normalize(&f.path);
            let real = canonical(&f.path);
            let clash = input_keys.iter().find(|(l, c, _)| {
                *l == lexical || matches!((c, &real), (Some(a), Some(b)) if a == b)
            });
            if let Some((_, _, input)) = clash {
                self.push(
                    f.loc,
                    f.field.clone(),
                    format!(
                        "{} ({}) is the same file as {input}; an output must not overwrite an input",
                        f.what,
                        normalize(&f.path).display()
                    ),
                );
                continue;
            }
            let key = real.unwrap_or(lexical);
            let label = format!("{} of {}", f.what, f.field);
            if let Some(other) = this_job.get(&key).or_else(|| self.all_outputs.get(&key)) {
                let other = other.clone();
                self.push(
                    f.loc,
                    f.field.clone(),
                    format!(
                        "{} ({}) is also written as {other}; every output file must be distinct",
                        f.what,
                        normalize(&f.path).display()
                    ),
                );
                continue;
            }
            this_job.insert(key, label);
        }
        self.all_outputs.extend(this_job);
        (self.problems.len() == before).then_some(spec)
    }
}

fn read_noise(cx: &mut Checker, node: &Node, path: &str) -> Option<NoiseSigma> {
    match &node.value {
        Value::Str(s) if s == "auto" => Some(NoiseSigma::Auto),
        Value::Int(_) | Value::Float(_) => cx.read_f64(node, path).map(NoiseSigma::Given),
        _ => {
            cx.expected(node, path, "a positive number of world units or `auto`");
            None
        }
    }
}

fn read_last_step(cx: &mut Checker, node: &Node, path: &str) -> Option<LastStep> {
    match &node.value {
        Value::Str(s) if s == "auto" => Some(LastStep::Auto),
        Value::Int(_) | Value::Float(_) => cx.read_f64(node, path).map(LastStep::Given),
        _ => {
            cx.expected(node, path, "a number in (0, 1] or `auto`");
            None
        }
    }
}

fn read_disagreement(cx: &mut Checker, node: &Node, path: &str) -> Option<DisagreementScale> {
    match &node.value {
        Value::Str(s) if s == "auto" => Some(DisagreementScale::Auto),
        Value::Int(_) | Value::Float(_) => cx.read_f64(node, path).map(DisagreementScale::Given),
        _ => {
            cx.expected(node, path, "a number ≥ 0 of world units or `auto`");
            None
        }
    }
}

fn read_fusion_mode(cx: &mut Checker, node: &Node, path: &str) -> Option<FusionMode> {
    cx.read_enum(
        node,
        path,
        &[
            ("robust", FusionMode::Robust),
            ("guarded", FusionMode::Guarded),
        ],
    )
}

fn read_registration(cx: &mut Checker, node: &Node, path: &str) -> Option<RegistrationMode> {
    cx.read_enum(
        node,
        path,
        &[
            ("off", RegistrationMode::Off),
            ("rigid", RegistrationMode::Rigid),
            ("warp", RegistrationMode::Warp),
            ("rigid_warp", RegistrationMode::RigidWarp),
            ("auto", RegistrationMode::Auto),
        ],
    )
}

fn read_non_finite(cx: &mut Checker, node: &Node, path: &str) -> Option<NonFinitePolicy> {
    cx.read_enum(
        node,
        path,
        &[
            ("fail", NonFinitePolicy::Fail),
            ("drop", NonFinitePolicy::Drop),
        ],
    )
}

fn read_interpolation(cx: &mut Checker, node: &Node, path: &str) -> Option<Interpolation> {
    cx.read_enum(
        node,
        path,
        &[
            ("linear", Interpolation::Linear),
            ("splat", Interpolation::Splat),
        ],
    )
}

fn read_triangulation(cx: &mut Checker, node: &Node, path: &str) -> Option<Triangulation> {
    cx.read_enum(
        node,
        path,
        &[
            ("scan", Triangulation::Scan),
            ("point", Triangulation::Point),
            ("auto", Triangulation::Auto),
        ],
    )
}

fn read_update(cx: &mut Checker, node: &Node, path: &str) -> Option<UpdateMode> {
    cx.read_enum(
        node,
        path,
        &[
            ("own", UpdateMode::Own),
            ("consensus", UpdateMode::Consensus),
        ],
    )
}

fn read_consensus_heights(cx: &mut Checker, node: &Node, path: &str) -> Option<ConsensusHeights> {
    cx.read_enum(
        node,
        path,
        &[
            ("quadric", ConsensusHeights::Quadric),
            ("interpolated", ConsensusHeights::Interpolated),
        ],
    )
}

fn read_own_height(cx: &mut Checker, node: &Node, path: &str) -> Option<OwnHeight> {
    cx.read_enum(
        node,
        path,
        &[("point", OwnHeight::Point), ("quadric", OwnHeight::Quadric)],
    )
}

fn read_crease_snap(cx: &mut Checker, node: &Node, path: &str) -> Option<CreaseSnap> {
    cx.read_enum(
        node,
        path,
        &[
            ("on", CreaseSnap::On),
            ("off", CreaseSnap::Off),
            ("auto", CreaseSnap::Auto),
        ],
    )
}

fn read_crease_sharpen(cx: &mut Checker, node: &Node, path: &str) -> Option<CreaseSharpen> {
    cx.read_enum(
        node,
        path,
        &[
            ("on", CreaseSharpen::On),
            ("off", CreaseSharpen::Off),
            ("auto", CreaseSharpen::Auto),
        ],
    )
}

fn read_thin_parts(cx: &mut Checker, node: &Node, path: &str) -> Option<ThinParts> {
    cx.read_enum(
        node,
        path,
        &[
            ("separate", ThinParts::Separate),
            ("off", ThinParts::Off),
            ("auto", ThinParts::Auto),
        ],
    )
}

fn read_twicing(cx: &mut Checker, node: &Node, path: &str) -> Option<Twicing> {
    cx.read_enum(
        node,
        path,
        &[
            ("on", Twicing::On),
            ("off", Twicing::Off),
            ("auto", Twicing::Auto),
        ],
    )
}

fn read_adaptive_radius(cx: &mut Checker, node: &Node, path: &str) -> Option<AdaptiveRadius> {
    cx.read_enum(
        node,
        path,
        &[
            ("on", AdaptiveRadius::On),
            ("off", AdaptiveRadius::Off),
            ("auto", AdaptiveRadius::Auto),
        ],
    )
}

fn read_direction(cx: &mut Checker, node: &Node, path: &str) -> Option<MoveDirection> {
    cx.read_enum(
        node,
        path,
        &[
            ("normal", MoveDirection::Normal),
            ("line_of_sight", MoveDirection::LineOfSight),
            ("auto", MoveDirection::Auto),
        ],
    )
}

fn read_normal_method(cx: &mut Checker, node: &Node, path: &str) -> Option<NormalMethod> {
    cx.read_enum(
        node,
        path,
        &[("pca", NormalMethod::Pca), ("robust", NormalMethod::Robust)],
    )
}

/// Why `name` is not usable as a file name (job names, scan names, which
/// become `<name>.ply` in `per_scan_dir`), or `None` when it is fine.
/// A scan of an `e57:` or `las:` file: name, pose, where its points are.
type ContainerScan = (String, Pose, ScanSource);

/// The Data3D of an E57 file that `wanted` selects (all when empty).
fn container_e57(file: &Path, wanted: &[String]) -> Result<Vec<ContainerScan>, String> {
    let all = crate::io::e57::list_scans(file).map_err(|e| e.to_string())?;
    let picked = crate::io::e57::select_scans(file, &all, wanted).map_err(|e| e.to_string())?;
    Ok(picked
        .into_iter()
        .map(|s| (s.name, s.pose, ScanSource::E57 { index: s.index }))
        .collect())
}

/// The strips (`point_source_id`) of a LAS/LAZ file that `wanted` selects by name or id
/// (all when empty), each with the identity pose (LAS coordinates are world coordinates).
fn container_las(file: &Path, wanted: &[String]) -> Result<Vec<ContainerScan>, String> {
    let f = crate::io::las::read_file(file).map_err(|e| e.to_string())?;
    let strips: Vec<(String, u16)> = crate::io::las::point_source_ids(&f)
        .iter()
        .map(|&(id, _)| (crate::io::las::strip_name(file, id), id))
        .collect();
    if strips.is_empty() {
        return Err(format!(
            "{}: the LAS/LAZ file has no points; expected at least one",
            file.display()
        ));
    }
    let picked: Vec<(String, u16)> = if wanted.is_empty() {
        strips
    } else {
        wanted
            .iter()
            .map(|w| {
                strips
                    .iter()
                    .find(|(n, id)| n == w || id.to_string() == *w)
                    .cloned()
                    .ok_or_else(|| {
                        let known: Vec<String> =
                            strips.iter().map(|(n, id)| format!("{id} '{n}'")).collect();
                        format!(
                            "{}: no strip named '{w}' or with point_source_id {w} (strips: {})",
                            file.display(),
                            known.join(", ")
                        )
                    })
            })
            .collect::<Result<_, _>>()?
    };
    Ok(picked
        .into_iter()
        .map(|(n, id)| {
            (
                n,
                Pose::identity(),
                ScanSource::Las {
                    point_source_id: Some(id),
                },
            )
        })
        .collect())
}

/// Whether `path` ends in `.<ext>` (any case).
fn has_extension(path: &Path, ext: &str) -> bool {
    path.extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| e.eq_ignore_ascii_case(ext))
}

fn file_name_problem(name: &str) -> Option<&'static str> {
    if name.is_empty() {
        return Some("is empty");
    }
    if name.trim() != name {
        return Some("must not start or end with whitespace");
    }
    if name.contains(['/', '\\']) {
        return Some("must not contain `/` or `\\`");
    }
    if name.starts_with('.') {
        return Some("must not start with `.`");
    }
    if name.chars().any(|c| c.is_control()) {
        return Some("must not contain control characters");
    }
    if name.contains(['<', '>', ':', '"', '|', '?', '*']) {
        return Some("must not contain any of < > : \" | ? * (it is used as a file name)");
    }
    if name.len() > 200 {
        return Some("is longer than 200 bytes");
    }
    None
}

/// The allowed word closest to `word`, if it is a plausible typo.
fn closest<'a>(word: &str, allowed: &[&'a str]) -> Option<&'a str> {
    allowed
        .iter()
        .map(|a| (edit_distance(word, a), *a))
        .filter(|(d, a)| *d <= 2 && *d < a.chars().count())
        .min_by_key(|(d, _)| *d)
        .map(|(_, a)| a)
}

fn edit_distance(a: &str, b: &str) -> usize {
    let b: Vec<char> = b.chars().collect();
    let mut prev: Vec<usize> = (0..=b.len()).collect();
    for (i, ca) in a.chars().enumerate() {
        let mut cur = vec![i + 1; b.len() + 1];
        for (j, cb) in b.iter().enumerate() {
            let cost = usize::from(ca != *cb);
            cur[j + 1] = (prev[j] + cost).min(prev[j + 1] + 1).min(cur[j] + 1);
        }
        prev = cur;
    }
    prev[b.len()]
}

/// Lexically removes `.` and resolves `..` against the preceding component.
fn normalize(path: &Path) -> PathBuf {
    let mut out = PathBuf::new();
    for c in path.components() {
        match c {
            Component::CurDir => {}
            Component::ParentDir => match out.components().next_back() {
                Some(Component::Normal(_)) => {
                    out.pop();
                }
                Some(Component::RootDir | Component::Prefix(_)) => {}
                _ => out.push(".."),
            },
            other => out.push(other.as_os_str()),
        }
    }
    out
}

/// The canonical path of `path`, or of its folder joined with its file name
/// when only the folder exists; `None` when neither exists.
fn canonical(path: &Path) -> Option<PathBuf> {
    if let Ok(c) = path.canonicalize() {
        return Some(c);
    }
    let lexical = normalize(path);
    let dir = lexical.parent()?.canonicalize().ok()?;
    Some(dir.join(lexical.file_name()?))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::params::NoiseSigma;

    /// The repository root (works both in the crate and when this file is
    /// compiled from elsewhere through `#[path]`).
    fn repo_root() -> PathBuf {
        let here = Path::new(file!());
        if here.is_absolute() {
            here.ancestors().nth(3).unwrap().to_path_buf()
        } else {
            PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        }
    }

    fn configs_dir() -> PathBuf {
        repo_root().join("configs")
    }

    fn parse_example(text: &str, name: &str) -> Config {
        let path = configs_dir().join(name);
        match parse_config(text, &path) {
            Ok(c) => c,
            Err(e) => panic!("{name} does not parse:\n{e}"),
        }
    }

    fn problems(text: &str) -> Vec<ConfigProblem> {
        match parse_config(text, &configs_dir().join("test.yaml")) {
            Ok(_) => panic!("expected the config to be refused:\n{text}"),
            Err(ConfigError::Invalid { problems, .. }) => problems,
            Err(e) => panic!("unexpected error {e}"),
        }
    }

    #[test]
    fn e57_and_las_jobs_take_their_scans_from_the_file() {
        let cfg = parse_example(
            "version: 1\njobs:\n  - name: e\n    e57: ../data/bunny3.e57\n    scans: [bun315, 0]\n    denoise: [bun000]\n    output: { e57: out/e.e57 }\n  - name: l\n    las: ../data/strips.laz\n    scans: [103, strips-101]\n    output: { las: out/l.las, merged: out/l.ply }\n",
            "formats.yaml",
        );
        let e = &cfg.jobs[0];
        let names: Vec<&str> = e.scans.iter().map(|s| s.name.as_str()).collect();
        assert_eq!(names, ["bun315", "bun000"]);
        assert_eq!(e.scans[0].source, ScanSource::E57 { index: 2 });
        assert_eq!(e.targets, [1]);
        assert!(e.scans[0].pose.translation.norm() > 0.01);
        assert!(e.output.e57.as_ref().unwrap().ends_with("out/e.e57"));
        let l = &cfg.jobs[1];
        let names: Vec<&str> = l.scans.iter().map(|s| s.name.as_str()).collect();
        assert_eq!(names, ["strips-103", "strips-101"]);
        assert_eq!(
            l.scans[1].source,
            ScanSource::Las {
                point_source_id: Some(101)
            }
        );
        assert!(l.output.las.is_some() && l.output.merged.is_some());
    }

    #[test]
    fn e57_and_las_keys_are_checked() {
        let p = problems(
            "version: 1\njobs:\n  - name: a\n    e57: ../data/bunny3.e57\n    stanford_conf: ../data/bunny/bun.conf\n    output: { merged: out/a.ply }\n  - name: b\n    e57: ../data/bunny3.e57\n    scans: [nine]\n    output: { e57: out/b.ply }\n  - name: c\n    scans:\n      - path: ../data/bunny3.e57\n    output: { las: out/c.las }\n  - name: d\n    las: ../data/strips.laz\n    output: { las: ../data/strips.laz }\n",
        );
        assert!(
            has(
                &p,
                4,
                "jobs[0].e57",
                "give one of `e57` and `stanford_conf`"
            ),
            "{p:#?}"
        );
        assert!(
            has(&p, 8, "jobs[1].e57", "no Data3D named or numbered 'nine'"),
            "{p:#?}"
        );
        assert!(
            has(&p, 10, "jobs[1].output.e57", "ending in `.e57`"),
            "{p:#?}"
        );
        assert!(
            has(
                &p,
                13,
                "jobs[2].scans[0].path",
                "name it with the job's `e57:` key"
            ),
            "{p:#?}"
        );
        assert!(
            has(&p, 17, "jobs[3].output.las", "must not overwrite an input"),
            "{p:#?}"
        );
    }

    fn has(problems: &[ConfigProblem], line: usize, field: &str, fragment: &str) -> bool {
        problems
            .iter()
            .any(|p| p.line == Some(line) && p.field == field && p.message.contains(fragment))
    }

    #[test]
    fn bunny_example() {
        let c = parse_example(include_str!("../../configs/bunny.yaml"), "bunny.yaml");
        assert_eq!(c.jobs.len(), 1);
        let job = &c.jobs[0];
        assert_eq!(job.name, "bunny");
        assert_eq!(job.scans.len(), 10);
        assert_eq!(job.targets, (0..10).collect::<Vec<_>>());
        assert_eq!(job.scans[0].name, "bun000");
        assert_eq!(job.scans[9].name, "ear_back");
        let data = repo_root().join("data/bunny");
        for s in &job.scans {
            assert!(s.path.is_absolute());
            assert_eq!(
                normalize(&s.path),
                normalize(&data.join(format!("{}.ply", s.name)))
            );
            assert!(s.path.exists(), "{} missing", s.path.display());
        }
        assert_eq!(job.params.noise_sigma, NoiseSigma::Auto);
        let merged = job.output.merged.as_ref().unwrap();
        assert_eq!(
            normalize(merged),
            normalize(&configs_dir().join("out/bunny/denoised.ply"))
        );
        assert_eq!(
            normalize(&job.output.per_scan_path("bun045").unwrap()),
            normalize(&configs_dir().join("out/bunny/scans/bun045.ply"))
        );
        assert!(!job.output.ascii);
    }

    #[test]
    fn reference_example_is_the_defaults() {
        let c = parse_example(
            include_str!("../../configs/reference.yaml"),
            "reference.yaml",
        );
        for job in &c.jobs {
            assert_eq!(job.params, Params::default(), "job {}", job.name);
        }
    }

    #[test]
    fn pose_example() {
        let c = parse_example(
            include_str!("../../configs/poses-matrix-quaternion.yaml"),
            "poses-matrix-quaternion.yaml",
        );
        let job = &c.jobs[0];
        let names: Vec<&str> = job.scans.iter().map(|s| s.name.as_str()).collect();
        assert_eq!(names, ["bun000", "bun045", "bun090", "top"]);
        assert_eq!(job.targets, [1, 2]);
        assert_eq!(job.scans[3].weight, Some(0.5));
        // The hand-written poses (quaternion and matrix forms) agree with bun.conf.
        let conf = conf::read_conf(&repo_root().join("data/bunny/bun.conf")).unwrap();
        for s in &job.scans {
            let file = s.path.file_name().unwrap().to_str().unwrap();
            let e = conf.iter().find(|e| e.file == file).unwrap();
            assert!(
                (s.pose.rotation - e.pose.rotation).abs().max() < 1e-9,
                "{}",
                s.name
            );
            assert!(
                (s.pose.translation - e.pose.translation).norm() < 1e-12,
                "{}",
                s.name
            );
        }
    }

    #[test]
    fn batch_example_merges_params() {
        let c = parse_example(include_str!("../../configs/batch.yaml"), "batch.yaml");
        assert_eq!(c.jobs.len(), 2);
        let (a, b) = (&c.jobs[0], &c.jobs[1]);
        assert_eq!(a.targets.len(), 10);
        assert_eq!(b.targets, [0, 1, 7]);
        assert_eq!(a.params.flow.update, UpdateMode::Own);
        assert_eq!(a.params.flow.iterations, 20);
        assert_eq!(a.params.flow.fidelity, 0.2);
        assert_eq!(b.params.flow.update, UpdateMode::Consensus);
        assert_eq!(b.params.flow.iterations, 10);
        assert_eq!(b.params.flow.fidelity, 0.05);
        assert_eq!(b.params.noise_sigma, NoiseSigma::Given(0.0003));
        assert_eq!((b.params.grid.size, b.params.grid.window), (25, 9));
        assert_eq!(b.params.non_finite, NonFinitePolicy::Drop);
        assert_eq!(a.params.non_finite, NonFinitePolicy::Fail);
        assert!(b.output.ascii && !a.output.ascii);
    }

    #[test]
    fn params_merge_field_by_field() {
        let text = "\
version: 1
params:
  noise_sigma: 0.001
  grid: { size: 31 }
  flow: { iterations: 5, update: own }
jobs:
  - name: a
    scans: [{ path: a.ply }, { path: b.ply }]
    params:
      flow: { iterations: 3 }
      normals: { seed: 7 }
      non_finite: drop
    output: { merged: out/a.ply }
  - name: b
    scans: [{ path: a.ply }]
    output: { per_scan_dir: out/b, ascii: true }
";
        let c = parse_config(text, &configs_dir().join("merge.yaml")).unwrap();
        let (a, b) = (&c.jobs[0].params, &c.jobs[1].params);
        let mut want = Params {
            noise_sigma: NoiseSigma::Given(0.001),
            ..Params::default()
        };
        want.grid.size = 31;
        want.flow.iterations = 5;
        want.flow.update = UpdateMode::Own;
        assert_eq!(*b, want);
        want.flow.iterations = 3;
        want.normals.seed = 7;
        want.non_finite = NonFinitePolicy::Drop;
        assert_eq!(*a, want);
        assert!(c.jobs[1].output.ascii);
        assert_eq!(c.jobs[1].output.merged, None);
        assert_eq!(
            c.jobs[1].output.per_scan_path("a").unwrap(),
            configs_dir().join("out/b/a.ply")
        );
    }

    #[test]
    fn poses_and_names() {
        let h = std::f64::consts::FRAC_1_SQRT_2;
        let text = format!(
            "\
version: 1
jobs:
  - name: j
    scans:
      - {{ path: sub/one.ply, matrix: [0,-1,0,1, 1,0,0,2, 0,0,1,3, 0,0,0,1], weight: 2 }}
      - {{ path: two.ply, translation: [1, 2, 3], quaternion: [0, 0, {h}, {h}], name: second }}
      - {{ path: /abs/three.ply }}
    denoise: [second, 0]
    output: {{ merged: out.ply }}
"
        );
        let c = parse_config(&text, Path::new("/cfg/dir/x.yaml")).unwrap();
        let job = &c.jobs[0];
        let names: Vec<&str> = job.scans.iter().map(|s| s.name.as_str()).collect();
        assert_eq!(names, ["one", "second", "three"]);
        assert_eq!(job.scans[0].path, Path::new("/cfg/dir/sub/one.ply"));
        assert_eq!(job.scans[2].path, Path::new("/abs/three.ply"));
        assert_eq!(job.scans[0].weight, Some(2.0));
        assert_eq!(job.scans[1].weight, None);
        assert!(
            (job.scans[0].pose.rotation - job.scans[1].pose.rotation)
                .abs()
                .max()
                < 1e-12
        );
        assert_eq!(job.scans[2].pose, Pose::identity());
        assert_eq!(job.targets, [0, 1]);
        assert_eq!(
            job.output.merged.as_deref(),
            Some(Path::new("/cfg/dir/out.ply"))
        );
    }

    /// `normals.crease_snap` takes `on`, `off` or `auto` (YAML's booleans are not among them).
    #[test]
    fn crease_snap_is_on_off_or_auto() {
        let text = "\
version: 1
params:
  normals: { crease_snap: true }
jobs:
  - name: a
    scans: [{ path: a.ply }]
    output: { merged: out.ply }
";
        let p = problems(text);
        assert!(
            has(&p, 3, "params.normals.crease_snap", "`on`, `off`, `auto`"),
            "{p:#?}"
        );
        let off = text.replace("crease_snap: true", "crease_snap: off");
        let c = parse_config(&off, &configs_dir().join("test.yaml")).unwrap();
        assert_eq!(c.jobs[0].params.normals.crease_snap, CreaseSnap::Off);
    }

    /// `neighbors.adaptive_radius` takes `on`, `off` or `auto` (the default).
    #[test]
    fn adaptive_radius_is_on_off_or_auto() {
        let text = "\
version: 1
params:
  neighbors: { adaptive_radius: 0.05 }
jobs:
  - name: a
    scans: [{ path: a.ply }]
    output: { merged: out.ply }
";
        let p = problems(text);
        assert!(
            has(
                &p,
                3,
                "params.neighbors.adaptive_radius",
                "`on`, `off`, `auto`"
            ),
            "{p:#?}"
        );
        let off = text.replace("adaptive_radius: 0.05", "adaptive_radius: off");
        let c = parse_config(&off, &configs_dir().join("test.yaml")).unwrap();
        assert_eq!(
            c.jobs[0].params.neighbors.adaptive_radius,
            AdaptiveRadius::Off
        );
        let c = parse_config(
            &text.replace("  neighbors: { adaptive_radius: 0.05 }\n", ""),
            &configs_dir().join("test.yaml"),
        )
        .unwrap();
        assert_eq!(
            c.jobs[0].params.neighbors.adaptive_radius,
            AdaptiveRadius::Auto
        );
    }

    /// `flow.twicing` takes `on`, `off` or `auto` (the default).
    #[test]
    fn twicing_is_on_off_or_auto() {
        let text = "\
version: 1
params:
  flow: { twicing: yes }
jobs:
  - name: a
    scans: [{ path: a.ply }]
    output: { merged: out.ply }
";
        let p = problems(text);
        assert!(
            has(&p, 3, "params.flow.twicing", "`on`, `off`, `auto`"),
            "{p:#?}"
        );
        let off = text.replace("twicing: yes", "twicing: off");
        let c = parse_config(&off, &configs_dir().join("test.yaml")).unwrap();
        assert_eq!(c.jobs[0].params.flow.twicing, Twicing::Off);
        let c = parse_config(
            &text.replace("  flow: { twicing: yes }\n", ""),
            &configs_dir().join("test.yaml"),
        )
        .unwrap();
        assert_eq!(c.jobs[0].params.flow.twicing, Twicing::Auto);
    }

    #[test]
    fn neighbors_slabs_is_a_boolean_off_by_default() {
        let text = "\
version: 1
params:
  neighbors: { slabs: maybe }
jobs:
  - name: a
    scans: [{ path: a.ply }]
    output: { merged: out.ply }
";
        let p = problems(text);
        assert!(
            has(&p, 3, "params.neighbors.slabs", "`true` or `false`"),
            "{p:#?}"
        );
        let on = text.replace("slabs: maybe", "slabs: true");
        let c = parse_config(&on, &configs_dir().join("test.yaml")).unwrap();
        assert!(c.jobs[0].params.neighbors.slabs);
        let c = parse_config(
            &text.replace("  neighbors: { slabs: maybe }\n", ""),
            &configs_dir().join("test.yaml"),
        )
        .unwrap();
        assert!(!c.jobs[0].params.neighbors.slabs);
    }

    #[test]
    fn crease_sharpen_is_on_off_or_auto() {
        let text = "\
version: 1
params:
  normals: { crease_sharpen: yes }
jobs:
  - name: a
    scans: [{ path: a.ply }]
    output: { merged: out.ply }
";
        let p = problems(text);
        assert!(
            has(
                &p,
                3,
                "params.normals.crease_sharpen",
                "`on`, `off`, `auto`"
            ),
            "{p:#?}"
        );
        let on = text.replace("crease_sharpen: yes", "crease_sharpen: on");
        let c = parse_config(&on, &configs_dir().join("test.yaml")).unwrap();
        assert_eq!(c.jobs[0].params.normals.crease_sharpen, CreaseSharpen::On);
        let c = parse_config(
            &text.replace("  normals: { crease_sharpen: yes }\n", ""),
            &configs_dir().join("test.yaml"),
        )
        .unwrap();
        assert_eq!(c.jobs[0].params.normals.crease_sharpen, CreaseSharpen::Auto);
    }

    /// The crease test's normal filter: rounds 0–100, an angle in (0, 90) degrees.
    #[test]
    fn crease_filter_is_read_and_checked() {
        let text = "\
version: 1
params:
  normals: { crease_filter_rounds: 101, crease_filter_smooth: 200, crease_filter_angle: 90 }
jobs:
  - name: a
    scans: [{ path: a.ply }]
    output: { merged: out.ply }
";
        let p = problems(text);
        assert!(
            has(&p, 3, "params.normals.crease_filter_rounds", "0 to 100"),
            "{p:#?}"
        );
        assert!(
            has(&p, 3, "params.normals.crease_filter_smooth", "0 to 100"),
            "{p:#?}"
        );
        assert!(
            has(&p, 3, "params.normals.crease_filter_angle", "(0, 90)"),
            "{p:#?}"
        );
        let good = text
            .replace("rounds: 101", "rounds: 0")
            .replace("smooth: 200", "smooth: 3")
            .replace("angle: 90", "angle: 12.5");
        let c = parse_config(&good, &configs_dir().join("test.yaml")).unwrap();
        let n = &c.jobs[0].params.normals;
        assert_eq!((n.crease_filter_rounds, n.crease_filter_smooth), (0, 3));
        assert_eq!(n.crease_filter_angle, 12.5);
    }

    #[test]
    fn triangulation_is_scan_point_or_auto() {
        let text = "\
version: 1
params:
  grid: { triangulation: delaunay }
jobs:
  - name: a
    scans: [{ path: a.ply }]
    output: { merged: out.ply }
";
        let p = problems(text);
        assert!(
            has(
                &p,
                3,
                "params.grid.triangulation",
                "`scan`, `point`, `auto`"
            ),
            "{p:#?}"
        );
        let point = text.replace("triangulation: delaunay", "triangulation: point");
        let c = parse_config(&point, &configs_dir().join("test.yaml")).unwrap();
        assert_eq!(c.jobs[0].params.grid.triangulation, Triangulation::Point);
        let default = parse_config(
            &text.replace("grid: { triangulation: delaunay }", "grid: {}"),
            &configs_dir().join("test.yaml"),
        )
        .unwrap();
        assert_eq!(
            default.jobs[0].params.grid.triangulation,
            Triangulation::Auto
        );
    }

    #[test]
    fn many_problems_are_reported_together() {
        let text = "\
version: 1
params:
  grid: { size: 20 }
jobs:
  - name: a
    scans: [{ path: a.ply, colour: red }]
    params: { flow: { dt: 0.3, iterations: yes } }
    output: { merged: a.ply, ascii: yes }
  - name: b
    scans: [{ path: b.ply, weight: 0 }]
    denoise: [3]
    output: {}
";
        let p = problems(text);
        assert!(has(&p, 3, "params.grid.size", "odd number"), "{p:#?}");
        assert!(has(
            &p,
            6,
            "jobs[0].scans[0].colour",
            "unknown field `colour`"
        ));
        assert!(has(&p, 7, "jobs[0].params.flow.dt", "(0, 0.25]"));
        assert!(has(
            &p,
            7,
            "jobs[0].params.flow.iterations",
            "non-negative integer"
        ));
        assert!(has(
            &p,
            8,
            "jobs[0].output.merged",
            "must not overwrite an input"
        ));
        assert!(has(
            &p,
            8,
            "jobs[0].output.ascii",
            "`true` or `false`, got `yes`"
        ));
        assert!(has(&p, 10, "jobs[1].scans[0].weight", "positive finite"));
        assert!(has(&p, 11, "jobs[1].denoise[0]", "out of range"));
        assert!(has(&p, 12, "jobs[1].output", "at least one of `merged`"));
        // The top-level grid.size problem is reported once, not once per job.
        assert_eq!(
            p.iter().filter(|x| x.field == "params.grid.size").count(),
            1
        );
        // Sorted by line.
        assert!(p.windows(2).all(|w| w[0].line <= w[1].line));
        let err = parse_config(text, Path::new("cfg/t.yaml")).unwrap_err();
        let shown = err.to_string();
        assert_eq!(shown.lines().count(), p.len());
        assert!(shown.lines().any(|l| l.starts_with("cfg/t.yaml:7:")
            && l.contains(": jobs[0].params.flow.dt: expected in (0, 0.25]")));
    }

    #[test]
    fn range_problem_of_a_default_points_at_the_related_value() {
        let text = "\
version: 1
jobs:
  - name: a
    scans: [{ path: a.ply }]
    params:
      grid: { size: 9 }
    output: { merged: o.ply }
";
        let p = problems(text);
        assert_eq!(p.len(), 1, "{p:#?}");
        assert_eq!(p[0].line, Some(6));
        assert_eq!(p[0].field, "jobs[0].params.grid.window");
        assert!(
            p[0].message.contains("at most grid.size − 4 = 5"),
            "{}",
            p[0].message
        );
        assert!(
            p[0].message.contains("jobs[0].params.grid.size"),
            "{}",
            p[0].message
        );
    }

    #[test]
    fn top_level_value_broken_by_a_job_override_names_the_job() {
        let text = "\
version: 1
params: { grid: { window: 9 } }
jobs:
  - name: ok
    scans: [{ path: a.ply }]
    output: { merged: o1.ply }
  - name: small
    scans: [{ path: a.ply }]
    params: { grid: { size: 11 } }
    output: { merged: o2.ply }
";
        let p = problems(text);
        assert_eq!(p.len(), 1, "{p:#?}");
        assert_eq!(
            (p[0].line, p[0].field.as_str()),
            (Some(2), "params.grid.window")
        );
        assert!(p[0].message.contains("job `small`"), "{}", p[0].message);
    }

    #[test]
    fn syntax_errors_have_a_location() {
        let p = problems("version: 1\njobs: [\n  name: x\n");
        assert_eq!(p.len(), 1);
        assert!(
            p[0].line.is_some() && p[0].message.starts_with("invalid YAML"),
            "{p:#?}"
        );
        let p = problems("");
        assert!(p[0].message.contains("empty"));
        let p = problems("- 1\n- 2\n");
        assert!(p[0].message.contains("expected a mapping"), "{p:#?}");
    }

    #[test]
    fn stanford_conf_problems_name_the_conf_file_and_line() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(
            dir.path().join("scans.conf"),
            "camera 0 0 0 0 0 0 1\nbmesh a.ply 0 0 0 0 0 0 1\nbmesh b.ply 0 0 0 0 0 1\n",
        )
        .unwrap();
        let text = "version: 1\njobs:\n  - name: j\n    stanford_conf: scans.conf\n    output: { merged: o.ply }\n";
        let cfg = dir.path().join("c.yaml");
        let err = parse_config(text, &cfg).unwrap_err();
        let p = err.problems();
        assert_eq!(p.len(), 1, "{p:#?}");
        assert_eq!(p[0].line, Some(4));
        assert_eq!(p[0].field, "jobs[0].stanford_conf");
        assert!(
            p[0].message.contains("scans.conf:3: expected"),
            "{}",
            p[0].message
        );

        let err = parse_config(&text.replace("scans.conf", "none.conf"), &cfg).unwrap_err();
        assert!(err.problems()[0].message.contains("cannot read"), "{err}");

        // Fixed conf; conf scans come first and resolve against the conf's folder.
        std::fs::create_dir(dir.path().join("sub")).unwrap();
        std::fs::write(
            dir.path().join("sub/scans.conf"),
            "bmesh a.ply 0 0 0 0 0 0 1\nbmesh b.ply 1 0 0 0 0 0 1\n",
        )
        .unwrap();
        let text = "version: 1\njobs:\n  - name: j\n    stanford_conf: sub/scans.conf\n    scans: [{ path: c.ply }]\n    denoise: [b, c]\n    output: { per_scan_dir: out }\n";
        let c = parse_config(text, &cfg).unwrap();
        let job = &c.jobs[0];
        let names: Vec<&str> = job.scans.iter().map(|s| s.name.as_str()).collect();
        assert_eq!(names, ["a", "b", "c"]);
        assert_eq!(job.scans[0].path, dir.path().join("sub/a.ply"));
        assert_eq!(job.targets, [1, 2]);
        assert!(job.notes.is_empty());

        // A support mesh (`mesh` line) is skipped with a note naming the conf and line.
        std::fs::write(
            dir.path().join("sub/scans.conf"),
            "camera 0 0 0 0 0 0 1\nmesh cyl 0 0 0 0 0 0 -1\nbmesh a.ply 0 0 0 0 0 0 1\n",
        )
        .unwrap();
        let text = "version: 1\njobs:\n  - name: j\n    stanford_conf: sub/scans.conf\n    output: { merged: o.ply }\n";
        let c = parse_config(text, &cfg).unwrap();
        let job = &c.jobs[0];
        assert_eq!(job.scans.len(), 1);
        assert_eq!(job.notes.len(), 1, "{:?}", job.notes);
        assert!(
            job.notes[0].contains("scans.conf:2") && job.notes[0].contains("`mesh cyl`"),
            "{}",
            job.notes[0]
        );
    }

    #[test]
    fn outputs_equal_to_inputs_through_symlinks_are_refused() {
        let dir = tempfile::tempdir().unwrap();
        let data = dir.path().join("data");
        std::fs::create_dir(&data).unwrap();
        std::fs::write(data.join("a.ply"), "ply\n").unwrap();
        #[cfg(unix)]
        {
            std::os::unix::fs::symlink(&data, dir.path().join("link")).unwrap();
            let text = "version: 1\njobs:\n  - name: j\n    scans: [{ path: data/a.ply }]\n    output: { per_scan_dir: link }\n";
            let err = parse_config(text, &dir.path().join("c.yaml")).unwrap_err();
            let p = err.problems();
            assert_eq!(p.len(), 1, "{p:#?}");
            assert_eq!(p[0].field, "jobs[0].output.per_scan_dir");
            assert!(
                p[0].message.contains("per-scan output of scan `a`"),
                "{}",
                p[0].message
            );
        }
        // A per-scan output of a scan not being denoised is never written.
        let text = "version: 1\njobs:\n  - name: j\n    scans: [{ path: data/a.ply }, { path: b.ply }]\n    denoise: [b]\n    output: { per_scan_dir: data }\n";
        assert!(parse_config(text, &dir.path().join("c.yaml")).is_ok());
    }

    #[test]
    fn two_writers_of_one_file_are_refused() {
        let text = "\
version: 1
jobs:
  - name: a
    scans: [{ path: x.ply }]
    output: { merged: out/x.ply, per_scan_dir: out }
  - name: b
    scans: [{ path: y.ply }]
    output: { merged: ./out/../out/y.ply }
  - name: c
    scans: [{ path: z.ply }]
    output: { merged: out/y.ply }
";
        let p = problems(text);
        assert!(
            has(&p, 5, "jobs[0].output.per_scan_dir", "also written"),
            "{p:#?}"
        );
        assert!(
            has(&p, 11, "jobs[2].output.merged", "jobs[1].output.merged"),
            "{p:#?}"
        );
    }

    #[test]
    fn missing_config_file_is_an_io_error() {
        let dir = tempfile::tempdir().unwrap();
        let err = load_config(&dir.path().join("none.yaml")).unwrap_err();
        assert!(matches!(err, ConfigError::Io { .. }));
        assert!(err.problems().is_empty());
    }

    #[test]
    fn load_config_reads_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("c.yaml");
        std::fs::write(
            &path,
            "version: 1\njobs:\n  - name: j\n    scans: [{ path: a.ply }]\n    output: { merged: o.ply }\n",
        )
        .unwrap();
        let c = load_config(&path).unwrap();
        assert_eq!(c.path, path);
        assert_eq!(c.jobs[0].scans[0].path, dir.path().join("a.ply"));
    }

    #[test]
    fn normalize_is_lexical() {
        assert_eq!(normalize(Path::new("/a/./b/../c")), Path::new("/a/c"));
        assert_eq!(normalize(Path::new("/../a")), Path::new("/a"));
        assert_eq!(normalize(Path::new("../a/../../b")), Path::new("../../b"));
        assert_eq!(normalize(Path::new("a/b/../../..")), Path::new(".."));
    }

    /// Every fixture in tests/fixtures/configs/invalid starts with
    /// `# expect: LINE: FIELD: FRAGMENT`; the config must be refused with a
    /// problem on that line, for that field (`-` for none), whose message
    /// contains FRAGMENT.
    macro_rules! fixtures {
        ($($name:literal),* $(,)?) => {
            &[$(($name, include_str!(concat!("../../tests/fixtures/configs/invalid/", $name)))),*]
        };
    }
    const FIXTURES: &[(&str, &str)] = fixtures![
        "unknown-key.yaml",
        "wrong-type.yaml",
        "yes-for-bool.yaml",
        "yes-for-number.yaml",
        "duplicate-key.yaml",
        "even-grid-size.yaml",
        "window-not-below-size.yaml",
        "dt-too-large.yaml",
        "k-min-too-small.yaml",
        "negative-noise-sigma.yaml",
        "negative-fidelity.yaml",
        "matrix-and-quaternion.yaml",
        "translation-without-quaternion.yaml",
        "non-rigid-matrix.yaml",
        "unknown-denoise-name.yaml",
        "denoise-index-out-of-range.yaml",
        "duplicate-job-name.yaml",
        "duplicate-scan-name.yaml",
        "unsafe-job-name.yaml",
        "output-equals-input.yaml",
        "no-output.yaml",
        "no-scans.yaml",
        "missing-version.yaml",
        "version-2.yaml",
        "yaml-syntax.yaml",
    ];

    #[test]
    fn invalid_fixtures_fail_as_documented() {
        let dir = repo_root().join("tests/fixtures/configs/invalid");
        for (name, text) in FIXTURES {
            let expect = text
                .lines()
                .find_map(|l| l.strip_prefix("# expect: "))
                .unwrap_or_else(|| panic!("{name} has no `# expect:` line"));
            let mut parts = expect.splitn(3, ": ");
            let line: usize = parts.next().unwrap().parse().unwrap();
            let field = match parts.next().unwrap() {
                "-" => "",
                f => f,
            };
            let fragment = parts.next().unwrap();
            let path = dir.join(name);
            let err = match parse_config(text, &path) {
                Ok(_) => panic!("{name} was accepted"),
                Err(e) => e,
            };
            let p = err.problems();
            assert!(
                has(p, line, field, fragment),
                "{name}: no problem at line {line} for `{field}` containing `{fragment}`:\n{err}"
            );
            for problem in p {
                assert!(
                    problem.line.is_some(),
                    "{name}: problem without a line: {problem:?}"
                );
            }
            let shown = err.to_string();
            let prefix = format!("{}:{line}:", path.display());
            assert!(
                shown.lines().any(|l| l.starts_with(&prefix)),
                "{name}: {shown}"
            );
        }
    }

    #[test]
    fn every_fixture_is_tested() {
        let dir = repo_root().join("tests/fixtures/configs/invalid");
        let mut on_disk: Vec<String> = std::fs::read_dir(&dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .filter(|n| n.ends_with(".yaml"))
            .collect();
        on_disk.sort();
        let mut listed: Vec<String> = FIXTURES.iter().map(|(n, _)| n.to_string()).collect();
        listed.sort();
        assert_eq!(on_disk, listed);
    }
}

#[cfg(test)]
mod scan_sigma_tests {
    use super::*;

    #[test]
    fn per_scan_noise_sigma_is_read_and_checked() {
        let path = Path::new("/tmp/per-scan.yaml");
        let ok = "version: 1\njobs:\n  - name: j\n    scans:\n      - { path: a.ply, noise_sigma: 0.001 }\n      - { path: b.ply }\n    output: { merged: out.ply }\n";
        let cfg = parse_config(ok, path).unwrap();
        assert_eq!(cfg.jobs[0].scans[0].noise_sigma, Some(0.001));
        assert_eq!(cfg.jobs[0].scans[1].noise_sigma, None);
        let bad = ok.replace("0.001", "-2");
        let err = parse_config(&bad, path).unwrap_err().to_string();
        assert!(
            err.contains("per-scan.yaml:5:") && err.contains("noise_sigma"),
            "{err}"
        );
    }
}
