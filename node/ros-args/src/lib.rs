//! `--ros-args` handling with rcl's semantics, because ros2-client does not parse them.
//!
//! This is a port of the rules in rcl 9.2 (Jazzy) `arguments.c`, `lexer.c`, `remap.c`,
//! `expand_topic_name.c`, rcl_yaml_param_parser `parse.c`, and rclcpp 29
//! `resolve_parameter_overrides.cpp` / `parameter_map.cpp`:
//!
//! * `--ros-args` opens a ROS section, `--` closes it; several sections are allowed and anything
//!   outside them is returned untouched. Outside a section a bare `from:=to` is still taken as a
//!   remap rule, as rcl does (deprecated form, reported in [`RosArgs::warnings`]).
//! * Inside a section: `-r/--remap`, `-p/--param`, `--params-file`, `--log-level`,
//!   `--log-file-name`, `--log-config-file`, `-e/--enclave`, `--enable-/--disable-`
//!   `stdout-logs`/`rosout-logs`/`external-lib-logs`. A flag whose value does not parse is an
//!   error; any other argument is collected and reported as unknown (rclcpp and rclpy refuse to
//!   start a node with unknown ROS arguments).
//! * Parameter files are read when the arguments are parsed (as rcl does), and they and `-p`
//!   rules go into one store in command-line order. For a node, every entry whose node name
//!   matches (`/**`, `/*`, exact) contributes in the order the entry first appeared, later
//!   values replacing earlier ones (rclcpp's rule).
//!
//! Deliberate differences from rcl, all of which turn silent surprises into errors or fix a bug:
//! a value of another type replaces an earlier one (rcl keeps both and rclcpp then returns the
//! first type it checks); empty arrays, empty maps and `-p name:=` comments-only values are
//! rejected at parse time (rclcpp throws "No parameter value set" later); a parameter file whose
//! top level is not a mapping is an error; duplicated keys in one YAML mapping are an error
//! (saphyr follows the YAML spec; libyaml-based rcl merges them); hexadecimal floats and
//! `nan(...)` payloads are strings here, not doubles.
//! Each is covered by a test below.

#![forbid(unsafe_code)]

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use ros2_client::ParameterValue;
use saphyr::{LoadableYamlNode, MarkedYaml, Scalar, YamlData};

/// Why the ROS arguments could not be used. Each message names the argument or file at fault.
#[derive(Debug, thiserror::Error)]
pub enum RosArgsError {
    /// Arguments inside a `--ros-args` section that rcl does not know.
    #[error(
        "unknown ROS argument(s): {}; expected -r/--remap, -p/--param, --params-file, \
         --log-level, --log-file-name, --log-config-file, -e/--enclave, \
         --enable-/--disable-{{stdout,rosout,external-lib}}-logs, or `--` to end the ROS section",
        .0.iter().map(|a| format!("'{a}'")).collect::<Vec<_>>().join(", ")
    )]
    UnknownArgs(Vec<String>),
    /// A flag came last, with no value after it.
    #[error("'{flag}' at the end of the arguments needs a value: {expected}")]
    MissingValue {
        /// The flag, e.g. `-r`.
        flag: String,
        /// What should follow it.
        expected: &'static str,
    },
    /// A flag's value does not parse.
    #[error("couldn't parse '{flag} {value}': {reason}")]
    BadValue {
        /// The flag, e.g. `-p`.
        flag: String,
        /// The argument after it.
        value: String,
        /// What is wrong, and what was expected.
        reason: String,
    },
    /// A parameter file could not be read.
    #[error("couldn't read '--params-file {}': {source}", path.display())]
    ParamsFileIo {
        /// The file named after `--params-file`.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// A parameter file (or YAML text) is not valid ROS 2 parameter YAML.
    #[error("{origin}:{line}: {message}")]
    Yaml {
        /// The file path, or `<yaml>` for text given to [`parse_params_yaml`].
        origin: String,
        /// 1-based line of the offending YAML node.
        line: usize,
        /// What is wrong.
        message: String,
    },
    /// A node name, namespace or topic name is not valid in ROS 2.
    #[error("invalid {what} '{name}': {reason}")]
    InvalidName {
        /// `node name`, `namespace` or `topic name`.
        what: &'static str,
        /// The name.
        name: String,
        /// The rule it breaks.
        reason: String,
    },
}

/// rcutils log severities (`--log-level`), case-insensitive on the command line.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Severity {
    /// `unset`: defer to the parent logger.
    Unset,
    /// `debug`
    Debug,
    /// `info`
    Info,
    /// `warn`
    Warn,
    /// `error`
    Error,
    /// `fatal`
    Fatal,
}

impl Severity {
    fn parse(s: &str) -> Option<Self> {
        Some(match s.to_ascii_uppercase().as_str() {
            "UNSET" => Self::Unset,
            "DEBUG" => Self::Debug,
            "INFO" => Self::Info,
            "WARN" => Self::Warn,
            "ERROR" => Self::Error,
            "FATAL" => Self::Fatal,
            _ => return None,
        })
    }

    /// The ros2-client level for `/rosout`; `None` for [`Severity::Unset`].
    pub fn to_log_level(self) -> Option<ros2_client::ros2::LogLevel> {
        use ros2_client::ros2::LogLevel as L;
        match self {
            Self::Unset => None,
            Self::Debug => Some(L::Debug),
            Self::Info => Some(L::Info),
            Self::Warn => Some(L::Warn),
            Self::Error => Some(L::Error),
            Self::Fatal => Some(L::Fatal),
        }
    }
}

/// What a remap rule applies to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RemapKind {
    /// `from:=to`: topics and services.
    TopicOrService,
    /// `rostopic://from:=to`
    Topic,
    /// `rosservice://from:=to`
    Service,
    /// `__node:=name` (or `__name:=name`)
    NodeName,
    /// `__ns:=/namespace`
    Namespace,
}

/// One `-r [node:]from:=to` rule as rcl stores it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RemapRule {
    /// The `node:` prefix: the rule applies only to the node of that name.
    pub node: Option<String>,
    /// What the rule renames.
    pub kind: RemapKind,
    /// The match side as written (`foo`, `/foo`, `~/foo`); empty for node name and namespace.
    pub from: String,
    /// The replacement as written.
    pub to: String,
}

/// The ROS arguments of a command line, parsed.
#[derive(Debug, Clone, Default)]
pub struct RosArgs {
    remaps: Vec<RemapRule>,
    params: ParamStore,
    params_files: Vec<PathBuf>,
    log_level: Option<Severity>,
    logger_levels: Vec<(String, Severity)>,
    log_file_name: Option<String>,
    log_config_file: Option<PathBuf>,
    enclave: Option<String>,
    stdout_logs: Option<bool>,
    rosout_logs: Option<bool>,
    external_lib_logs: Option<bool>,
    warnings: Vec<String>,
}

/// Split a full command line (program name first) into the arguments that are not ROS
/// arguments, in their order, and the parsed ROS arguments. Parameter files are read here.
pub fn split(
    argv: impl IntoIterator<Item = String>,
) -> Result<(Vec<String>, RosArgs), RosArgsError> {
    let argv: Vec<String> = argv.into_iter().collect();
    let mut rest = Vec::new();
    let mut ros = RosArgs::default();
    let mut unknown = Vec::new();
    let mut in_ros = false;
    let mut i = 0;
    while i < argv.len() {
        let arg = argv[i].as_str();
        i += 1;
        if !in_ros {
            if arg == "--ros-args" {
                in_ros = true;
            } else if let Ok(rule) = parse_remap(arg) {
                ros.warnings.push(format!(
                    "Found remap rule '{arg}'. This syntax is deprecated. \
                     Use '--ros-args --remap {arg}' instead."
                ));
                ros.remaps.push(rule);
            } else {
                rest.push(arg.to_owned());
            }
            continue;
        }
        let expected = match arg {
            "--ros-args" => continue,
            "--" => {
                in_ros = false;
                continue;
            }
            "-p" | "--param" => "a parameter override rule [node:]name:=value",
            "-r" | "--remap" => "a remap rule [node:]from:=to",
            "--params-file" => "a parameter file path",
            "--log-level" => "a log level [logger:=]debug|info|warn|error|fatal|unset",
            "--log-file-name" => "a log file name prefix",
            "--log-config-file" => "a log configuration file path",
            "-e" | "--enclave" => "a security enclave path",
            _ => {
                if !ros.parse_log_flag(arg) {
                    unknown.push(arg.to_owned());
                }
                continue;
            }
        };
        let Some(value) = argv.get(i) else {
            return Err(RosArgsError::MissingValue { flag: arg.to_owned(), expected });
        };
        i += 1;
        let bad = |reason: String| RosArgsError::BadValue {
            flag: arg.to_owned(),
            value: value.clone(),
            reason,
        };
        match arg {
            "-p" | "--param" => {
                let (node, name, text) = parse_param_rule(value).map_err(bad)?;
                let v = parse_cli_value(text).map_err(bad)?;
                let idx = ros.params.node(&node);
                ros.params.set(idx, name, v);
            }
            "-r" | "--remap" => ros.remaps.push(parse_remap(value).map_err(bad)?),
            "--params-file" => {
                let path = PathBuf::from(value);
                let text = std::fs::read_to_string(&path)
                    .map_err(|source| RosArgsError::ParamsFileIo { path: path.clone(), source })?;
                load_params_yaml(&text, &path.display().to_string(), &mut ros.params)?;
                ros.params_files.push(path);
            }
            "--log-level" => ros.parse_log_level(value).map_err(bad)?,
            "--log-file-name" => ros.log_file_name = Some(value.clone()),
            "--log-config-file" => ros.log_config_file = Some(PathBuf::from(value)),
            _ => ros.enclave = Some(value.clone()),
        }
    }
    if !unknown.is_empty() {
        return Err(RosArgsError::UnknownArgs(unknown));
    }
    Ok((rest, ros))
}

/// Parse ROS 2 parameter YAML (the `--params-file` layout) and return the parameters it gives
/// the node `node_fqn` (e.g. `/densepcr`), sorted by name. Never panics.
pub fn parse_params_yaml(
    text: &str,
    node_fqn: &str,
) -> Result<Vec<(String, ParameterValue)>, RosArgsError> {
    let mut store = ParamStore::default();
    load_params_yaml(text, "<yaml>", &mut store)?;
    Ok(store.for_node(node_fqn))
}

/// The fully qualified name of a node: `/name` in the root namespace, else `ns/name`.
pub fn node_fqn(namespace: &str, name: &str) -> String {
    if namespace.ends_with('/') {
        format!("{namespace}{name}")
    } else {
        format!("{namespace}/{name}")
    }
}

impl RosArgs {
    /// The node's namespace and name after `__ns`/`__node` rules (the first matching rule
    /// wins; a `node:` prefix is compared with `default_name`), validated as rcl does.
    pub fn resolve_node(
        &self,
        default_ns: &str,
        default_name: &str,
    ) -> Result<(String, String), RosArgsError> {
        let first = |kind| {
            self.remaps
                .iter()
                .find(|r| r.kind == kind && r.node.as_deref().is_none_or(|n| n == default_name))
        };
        let name = first(RemapKind::NodeName).map_or(default_name, |r| r.to.as_str());
        let mut ns = first(RemapKind::Namespace).map_or(default_ns, |r| r.to.as_str()).to_owned();
        if !ns.starts_with('/') {
            ns.insert(0, '/');
        }
        validate_node_name(name).map_err(|reason| RosArgsError::InvalidName {
            what: "node name",
            name: name.to_owned(),
            reason,
        })?;
        validate_absolute(&ns, true).map_err(|reason| RosArgsError::InvalidName {
            what: "namespace",
            name: ns.clone(),
            reason,
        })?;
        Ok((ns, name.to_owned()))
    }

    /// The fully qualified name a topic `name` (relative, `~/private` or absolute) gets for the
    /// node `node_ns`/`node_name`: expanded, then remapped by the first matching rule.
    pub fn resolve_topic(
        &self,
        name: &str,
        node_ns: &str,
        node_name: &str,
    ) -> Result<String, RosArgsError> {
        self.resolve_name(name, node_ns, node_name, RemapKind::Topic)
    }

    /// As [`RosArgs::resolve_topic`], for service names.
    pub fn resolve_service(
        &self,
        name: &str,
        node_ns: &str,
        node_name: &str,
    ) -> Result<String, RosArgsError> {
        self.resolve_name(name, node_ns, node_name, RemapKind::Service)
    }

    fn resolve_name(
        &self,
        name: &str,
        ns: &str,
        node: &str,
        kind: RemapKind,
    ) -> Result<String, RosArgsError> {
        let invalid = |reason| RosArgsError::InvalidName {
            what: "topic name",
            name: name.to_owned(),
            reason,
        };
        let expanded = expand_topic_name(name, node, ns).map_err(invalid)?;
        let rule = self.remaps.iter().find(|r| {
            (r.kind == kind || r.kind == RemapKind::TopicOrService)
                && r.node.as_deref().is_none_or(|n| n == node)
                && expand_topic_name(&r.from, node, ns).is_ok_and(|m| m == expanded)
        });
        let out = match rule {
            Some(r) => expand_topic_name(&r.to, node, ns).map_err(invalid)?,
            None => expanded,
        };
        validate_absolute(&out, false).map_err(invalid)?;
        Ok(out)
    }

    /// The parameter overrides for the node `node_fqn` (e.g. `/densepcr`), from all
    /// `--params-file` and `-p` arguments with rclcpp's precedence, sorted by name.
    pub fn parameters_for(&self, node_fqn: &str) -> Vec<(String, ParameterValue)> {
        self.params.for_node(node_fqn)
    }

    /// The default logger level from `--log-level LEVEL` (the last one wins).
    pub fn log_level(&self) -> Option<Severity> {
        self.log_level
    }

    /// Per-logger levels from `--log-level name:=LEVEL`, in first-seen order.
    pub fn logger_levels(&self) -> &[(String, Severity)] {
        &self.logger_levels
    }

    /// The remap rules in command-line order.
    pub fn remaps(&self) -> &[RemapRule] {
        &self.remaps
    }

    /// The `--params-file` paths in command-line order.
    pub fn params_files(&self) -> &[PathBuf] {
        &self.params_files
    }

    /// `-e/--enclave`.
    pub fn enclave(&self) -> Option<&str> {
        self.enclave.as_deref()
    }

    /// `--log-file-name`.
    pub fn log_file_name(&self) -> Option<&str> {
        self.log_file_name.as_deref()
    }

    /// `--log-config-file`.
    pub fn log_config_file(&self) -> Option<&Path> {
        self.log_config_file.as_deref()
    }

    /// `--enable-stdout-logs` (true) / `--disable-stdout-logs` (false); last one wins.
    pub fn stdout_logs(&self) -> Option<bool> {
        self.stdout_logs
    }

    /// `--enable-rosout-logs` / `--disable-rosout-logs`.
    pub fn rosout_logs(&self) -> Option<bool> {
        self.rosout_logs
    }

    /// `--enable-external-lib-logs` / `--disable-external-lib-logs`.
    pub fn external_lib_logs(&self) -> Option<bool> {
        self.external_lib_logs
    }

    /// Warnings rcl would log while parsing (deprecated remap syntax), for the caller to log.
    pub fn warnings(&self) -> &[String] {
        &self.warnings
    }

    fn parse_log_flag(&mut self, arg: &str) -> bool {
        let (enable, suffix) = if let Some(s) = arg.strip_prefix("--enable-") {
            (true, s)
        } else if let Some(s) = arg.strip_prefix("--disable-") {
            (false, s)
        } else {
            return false;
        };
        let slot = match suffix {
            "stdout-logs" => &mut self.stdout_logs,
            "rosout-logs" => &mut self.rosout_logs,
            "external-lib-logs" => &mut self.external_lib_logs,
            _ => return false,
        };
        *slot = Some(enable);
        true
    }

    fn parse_log_level(&mut self, arg: &str) -> Result<(), String> {
        const BAD: &str = "expected debug, info, warn, error, fatal or unset (any case), \
                           optionally after a logger name and ':='";
        let mut lx = Lexer::new(arg);
        // rcl takes everything before the first `:=` as the logger name, whatever it lexes as.
        let named = loop {
            let (lexeme, _, _) = lx.peek();
            if lexeme == Lexeme::Separator {
                break true;
            }
            lx.accept();
            if lx.peek().0 == Lexeme::Eof {
                break false;
            }
        };
        if !named {
            let level = Severity::parse(arg).ok_or_else(|| BAD.to_owned())?;
            self.log_level = Some(level);
            return Ok(());
        }
        let name = lx.text_to(0, lx.pos);
        if name.is_empty() {
            return Err("the logger name before ':=' is empty".into());
        }
        lx.accept();
        let level = lx
            .expect(Lexeme::Token)
            .ok()
            .filter(|_| lx.peek().0 == Lexeme::Eof)
            .and_then(|(s, e)| Severity::parse(&lx.text_to(s, e)))
            .ok_or_else(|| BAD.to_owned())?;
        match self.logger_levels.iter_mut().find(|(n, _)| *n == name) {
            Some(slot) => slot.1 = level,
            None => self.logger_levels.push((name, level)),
        }
        Ok(())
    }
}

// ---------------------------------------------------------------------------------------------
// rcl's lexer (lexer.c), table for table, so that what rcl accepts is exactly what we accept.

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Lexeme {
    None,
    Eof,
    TildeSlash,
    UrlService,
    UrlTopic,
    Colon,
    Node,
    Ns,
    Separator,
    Backref,
    Token,
    ForwardSlash,
    WildOne,
    WildMulti,
    Dot,
}

/// A state: (else target, else movement, transitions (target, first, last)).
type State = (u8, u8, &'static [(u8, u8, u8)]);

const FIRST_TERMINAL: u8 = 32;
// Terminal numbering of lexer.c (T_TILDE_SLASH = 32 … T_DOT = 54).
const T_TILDE: u8 = 32;
const T_URL_SERVICE: u8 = 33;
const T_URL_TOPIC: u8 = 34;
const T_COLON: u8 = 35;
const T_NODE: u8 = 36;
const T_NS: u8 = 37;
const T_SEP: u8 = 38;
const T_BR1: u8 = 39;
const T_TOKEN: u8 = 48;
const T_SLASH: u8 = 49;
const T_WILD_ONE: u8 = 50;
const T_WILD_MULTI: u8 = 51;
const T_NONE: u8 = 53;
const T_DOT: u8 = 54;

const STATES: [State; 32] = [
    // S0
    (
        T_NONE,
        0,
        &[
            (T_SLASH, b'/', b'/'),
            (T_DOT, b'.', b'.'),
            (1, b'\\', b'\\'),
            (2, b'~', b'~'),
            (3, b'_', b'_'),
            (9, b'a', b'q'),
            (9, b's', b'z'),
            (9, b'A', b'Z'),
            (11, b'r', b'r'),
            (30, b'*', b'*'),
            (31, b':', b':'),
        ],
    ),
    (T_NONE, 0, &[(T_BR1, b'1', b'9')]), // S1 (BR1..BR9 share one lexeme here)
    (T_NONE, 0, &[(T_TILDE, b'/', b'/')]), // S2
    (10, 1, &[(4, b'_', b'_')]),         // S3
    (T_NONE, 0, &[(5, b'n', b'n')]),     // S4
    (T_NONE, 0, &[(T_NS, b's', b's'), (6, b'o', b'o'), (7, b'a', b'a')]), // S5
    (T_NONE, 0, &[(8, b'd', b'd')]),     // S6
    (T_NONE, 0, &[(8, b'm', b'm')]),     // S7
    (T_NONE, 0, &[(T_NODE, b'e', b'e')]), // S8
    (T_TOKEN, 1, &[(9, b'a', b'z'), (9, b'A', b'Z'), (9, b'0', b'9'), (10, b'_', b'_')]), // S9
    (T_TOKEN, 1, &[(9, b'a', b'z'), (9, b'A', b'Z'), (9, b'0', b'9')]), // S10
    (9, 1, &[(12, b'o', b'o')]),         // S11
    (9, 1, &[(13, b's', b's')]),         // S12
    (9, 1, &[(14, b't', b't'), (21, b's', b's')]), // S13
    (9, 1, &[(15, b'o', b'o')]),         // S14
    (9, 1, &[(16, b'p', b'p')]),         // S15
    (9, 1, &[(17, b'i', b'i')]),         // S16
    (9, 1, &[(18, b'c', b'c')]),         // S17
    (9, 1, &[(19, b':', b':')]),         // S18
    (9, 2, &[(20, b'/', b'/')]),         // S19
    (9, 3, &[(T_URL_TOPIC, b'/', b'/')]), // S20
    (9, 1, &[(22, b'e', b'e')]),         // S21
    (9, 1, &[(23, b'r', b'r')]),         // S22
    (9, 1, &[(24, b'v', b'v')]),         // S23
    (9, 1, &[(25, b'i', b'i')]),         // S24
    (9, 1, &[(26, b'c', b'c')]),         // S25
    (9, 1, &[(27, b'e', b'e')]),         // S26
    (9, 1, &[(28, b':', b':')]),         // S27
    (9, 2, &[(29, b'/', b'/')]),         // S28
    (9, 3, &[(T_URL_SERVICE, b'/', b'/')]), // S29
    (T_WILD_ONE, 1, &[(T_WILD_MULTI, b'*', b'*')]), // S30
    (T_COLON, 1, &[(T_SEP, b'=', b'=')]), // S31
];

/// The lexeme at the start of `text` and its length in bytes (lexer.c `rcl_lexer_analyze`).
fn analyze(text: &[u8]) -> (Lexeme, usize) {
    if text.is_empty() {
        return (Lexeme::Eof, 0);
    }
    let mut len = 0usize;
    let mut state = 0u8;
    while state < FIRST_TERMINAL {
        let Some(&(else_state, else_move, transitions)) = STATES.get(usize::from(state)) else {
            return (Lexeme::None, len.max(1));
        };
        // End of text reads as C's NUL; a byte no transition can match stands in for a real
        // NUL or non-ASCII byte (C's `char` is signed there and matches no range either).
        let at_end = len >= text.len();
        let c = text.get(len).map_or(0, |&b| if b == 0 { 0xFF } else { b });
        let hit = transitions.iter().find(|&&(_, lo, hi)| !at_end && lo <= c && c <= hi);
        let movement = match hit {
            Some(&(to, _, _)) => {
                state = to;
                0
            }
            None => {
                state = else_state;
                else_move
            }
        };
        if movement == 0 {
            if !at_end {
                len += 1;
            }
        } else {
            len = len.saturating_sub(usize::from(movement - 1));
        }
    }
    let lexeme = match state {
        T_TILDE => Lexeme::TildeSlash,
        T_URL_SERVICE => Lexeme::UrlService,
        T_URL_TOPIC => Lexeme::UrlTopic,
        T_COLON => Lexeme::Colon,
        T_NODE => Lexeme::Node,
        T_NS => Lexeme::Ns,
        T_SEP => Lexeme::Separator,
        T_BR1 => Lexeme::Backref,
        T_TOKEN => Lexeme::Token,
        T_SLASH => Lexeme::ForwardSlash,
        T_WILD_ONE => Lexeme::WildOne,
        T_WILD_MULTI => Lexeme::WildMulti,
        T_DOT => Lexeme::Dot,
        _ => Lexeme::None,
    };
    (lexeme, len)
}

/// rcl's two-lexeme lookahead buffer, reduced to a cursor (lexing is a pure function of it).
struct Lexer<'a> {
    text: &'a [u8],
    pos: usize,
}

impl<'a> Lexer<'a> {
    fn new(text: &'a str) -> Self {
        Self { text: text.as_bytes(), pos: 0 }
    }

    fn at(&self, pos: usize) -> (Lexeme, usize, usize) {
        let rest = self.text.get(pos..).unwrap_or_default();
        let (lexeme, len) = analyze(rest);
        (lexeme, pos, pos + len)
    }

    fn peek(&self) -> (Lexeme, usize, usize) {
        self.at(self.pos)
    }

    fn peek2(&self) -> (Lexeme, Lexeme) {
        let (first, _, end) = self.peek();
        (first, self.at(end).0)
    }

    fn accept(&mut self) {
        let (_, _, end) = self.peek();
        self.pos = end;
    }

    fn expect(&mut self, want: Lexeme) -> Result<(usize, usize), String> {
        let (got, start, end) = self.peek();
        if got != want {
            return Err(match got {
                Lexeme::Eof => format!("unexpected end, at character {}", start),
                _ => format!(
                    "unexpected '{}' at character {}",
                    self.text_to(start, end.max(start + 1)),
                    start
                ),
            });
        }
        self.pos = end;
        Ok((start, end))
    }

    /// The text between two lexeme boundaries; lossy because a `None` lexeme may end inside
    /// a multi-byte character.
    fn text_to(&self, start: usize, end: usize) -> String {
        let end = end.min(self.text.len());
        String::from_utf8_lossy(self.text.get(start..end).unwrap_or_default()).into_owned()
    }
}

/// One name token or wildcard of a remap match side (`_rcl_parse_resource_match_token`).
fn match_token(lx: &mut Lexer<'_>) -> Result<(), String> {
    match lx.peek().0 {
        Lexeme::Token => {
            lx.accept();
            Ok(())
        }
        Lexeme::WildOne | Lexeme::WildMulti => {
            Err("wildcards '*' and '**' are not implemented in remap rules (rcl)".into())
        }
        _ => lx.expect(Lexeme::Token).map(|_| ()).map_err(|e| format!("expected a name: {e}")),
    }
}

fn replacement_token(lx: &mut Lexer<'_>) -> Result<(), String> {
    match lx.peek().0 {
        Lexeme::Token => {
            lx.accept();
            Ok(())
        }
        Lexeme::Backref => Err("backreferences are not implemented (rcl)".into()),
        _ => lx.expect(Lexeme::Token).map(|_| ()).map_err(|e| format!("expected a name: {e}")),
    }
}

/// `_rcl_parse_remap_rule`.
fn parse_remap(arg: &str) -> Result<RemapRule, String> {
    let mut lx = Lexer::new(arg);
    let mut node = None;
    if lx.peek2() == (Lexeme::Token, Lexeme::Colon) {
        let (s, e) = lx.expect(Lexeme::Token)?;
        node = Some(lx.text_to(s, e));
        lx.expect(Lexeme::Colon)?;
    }
    let sep = |lx: &mut Lexer<'_>| {
        lx.expect(Lexeme::Separator).map_err(|e| format!("expected ':=': {e}"))
    };
    let rule = match lx.peek().0 {
        Lexeme::Node => {
            lx.accept();
            sep(&mut lx)?;
            let (s, e) = lx
                .expect(Lexeme::Token)
                .map_err(|e| format!("the new node name must be a valid name: {e}"))?;
            RemapRule { node, kind: RemapKind::NodeName, from: String::new(), to: lx.text_to(s, e) }
        }
        Lexeme::Ns => {
            lx.accept();
            sep(&mut lx)?;
            let start = lx.pos;
            lx.expect(Lexeme::ForwardSlash).map_err(|e| {
                format!("the namespace must be fully qualified (start with '/'): {e}")
            })?;
            while lx.expect(Lexeme::Token).is_ok() && lx.expect(Lexeme::ForwardSlash).is_ok() {}
            RemapRule {
                node,
                kind: RemapKind::Namespace,
                from: String::new(),
                to: lx.text_to(start, lx.text.len()),
            }
        }
        first => {
            let kind = match first {
                Lexeme::UrlTopic => RemapKind::Topic,
                Lexeme::UrlService => RemapKind::Service,
                _ => RemapKind::TopicOrService,
            };
            if kind != RemapKind::TopicOrService {
                lx.accept();
            }
            let start = lx.pos;
            if matches!(lx.peek().0, Lexeme::TildeSlash | Lexeme::ForwardSlash) {
                lx.accept();
            }
            match_token(&mut lx)?;
            while lx.peek().0 != Lexeme::Separator {
                lx.expect(Lexeme::ForwardSlash)
                    .map_err(|e| format!("expected '/' or ':=': {e}"))?;
                match_token(&mut lx)?;
            }
            let from = lx.text_to(start, lx.pos);
            sep(&mut lx)?;
            let start = lx.pos;
            if matches!(lx.peek().0, Lexeme::TildeSlash | Lexeme::ForwardSlash) {
                lx.accept();
            }
            replacement_token(&mut lx)?;
            while lx.peek().0 != Lexeme::Eof {
                lx.expect(Lexeme::ForwardSlash).map_err(|e| format!("expected '/': {e}"))?;
                replacement_token(&mut lx)?;
            }
            RemapRule { node, kind, from, to: lx.text_to(start, lx.pos) }
        }
    };
    lx.expect(Lexeme::Eof).map_err(|e| format!("trailing characters: {e}"))?;
    Ok(rule)
}

/// `_rcl_parse_param_rule`: node key (`/**` without a prefix), parameter name, raw YAML value.
fn parse_param_rule(arg: &str) -> Result<(String, String, &str), String> {
    let mut lx = Lexer::new(arg);
    let node = if lx.peek2() == (Lexeme::Token, Lexeme::Colon) {
        let (s, e) = lx.expect(Lexeme::Token)?;
        lx.expect(Lexeme::Colon)?;
        lx.text_to(s, e)
    } else {
        "/**".to_owned()
    };
    let start = lx.pos;
    loop {
        // name ( '.' name )*, where a name is a run of tokens and slashes
        match lx.peek().0 {
            Lexeme::Token | Lexeme::ForwardSlash => {}
            Lexeme::WildOne | Lexeme::WildMulti => {
                return Err("wildcards are not implemented in parameter names (rcl)".into());
            }
            _ => {
                return Err(format!(
                    "expected a parameter name like 'name' or 'group.name': {}",
                    lx.expect(Lexeme::Token).err().unwrap_or_default()
                ));
            }
        }
        while matches!(lx.peek().0, Lexeme::Token | Lexeme::ForwardSlash) {
            lx.accept();
        }
        if lx.peek().0 == Lexeme::Separator {
            break;
        }
        lx.expect(Lexeme::Dot).map_err(|e| format!("expected '.' or ':=' in the name: {e}"))?;
    }
    let name = lx.text_to(start, lx.pos);
    lx.accept();
    let value = arg.get(lx.pos..).unwrap_or_default();
    if value.is_empty() {
        return Err("the value after ':=' is empty".into());
    }
    Ok((node, name, value))
}

// ---------------------------------------------------------------------------------------------
// Names (rcl validate_topic_name.c, expand_topic_name.c; rmw validate_*.c).

fn validate_node_name(name: &str) -> Result<(), String> {
    if name.is_empty() {
        return Err("must not be empty".into());
    }
    if name.starts_with(|c: char| c.is_ascii_digit()) {
        return Err("must not start with a number".into());
    }
    if !name.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'_') {
        return Err("must contain only alphanumerics and '_'".into());
    }
    if name.len() > 255 {
        return Err("must not be longer than 255 characters".into());
    }
    Ok(())
}

/// rmw_validate_namespace (`is_namespace`) / rmw_validate_full_topic_name.
fn validate_absolute(name: &str, is_namespace: bool) -> Result<(), String> {
    if !name.starts_with('/') {
        return Err("must be absolute (start with '/')".into());
    }
    if name == "/" {
        return if is_namespace { Ok(()) } else { Err("must not be just '/'".into()) };
    }
    if name.ends_with('/') {
        return Err("must not end with '/'".into());
    }
    if !name.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'/') {
        return Err("must contain only alphanumerics, '_' and '/'".into());
    }
    if name.contains("//") {
        return Err("must not contain repeated '/'".into());
    }
    if name.split('/').any(|t| t.starts_with(|c: char| c.is_ascii_digit())) {
        return Err("a name token must not start with a number".into());
    }
    Ok(())
}

/// rcl_validate_topic_name: a relative, private (`~`) or absolute name with `{subst}`.
fn validate_topic_name(name: &str) -> Result<(), String> {
    let b = name.as_bytes();
    if b.is_empty() {
        return Err("must not be empty".into());
    }
    if b[0].is_ascii_digit() {
        return Err("must not start with a number".into());
    }
    if b.last() == Some(&b'/') {
        return Err("must not end with '/'".into());
    }
    let mut brace: Option<usize> = None;
    for (i, &c) in b.iter().enumerate() {
        match c {
            b'{' if brace.is_none() => brace = Some(i),
            b'}' if brace.is_some_and(|o| o + 1 < i) => brace = None,
            c if c.is_ascii_alphanumeric() => {
                if c.is_ascii_digit() && brace == Some(i.wrapping_sub(1)) {
                    return Err("a substitution must not start with a number".into());
                }
            }
            b'_' => {}
            b'/' if brace.is_none() => {}
            b'~' if i == 0 => {}
            b'~' => return Err("'~' is allowed only as the first character".into()),
            _ => {
                return Err(
                    "must contain only alphanumerics, '_', '/', a leading '~', and '{substitution}'"
                        .into(),
                );
            }
        }
    }
    if brace.is_some() {
        return Err("unmatched '{'".into());
    }
    if b.len() > 1 && b[0] == b'~' && b[1] != b'/' {
        return Err("'~' must be followed by '/'".into());
    }
    if b.windows(2).any(|w| w[0] == b'/' && w[1].is_ascii_digit()) {
        return Err("a name token must not start with a number".into());
    }
    Ok(())
}

/// rcl_expand_topic_name with the default substitutions `{node}`, `{ns}`, `{namespace}`.
fn expand_topic_name(name: &str, node: &str, ns: &str) -> Result<String, String> {
    validate_topic_name(name)?;
    validate_node_name(node).map_err(|e| format!("node name '{node}' {e}"))?;
    validate_absolute(ns, true).map_err(|e| format!("namespace '{ns}' {e}"))?;
    let join = |ns: &str, rest: &str| {
        if ns == "/" { format!("/{rest}") } else { format!("{ns}/{rest}") }
    };
    let mut out = match name.strip_prefix('~') {
        Some(rest) if ns == "/" => format!("/{node}{rest}"),
        Some(rest) => format!("{ns}/{node}{rest}"),
        None => name.to_owned(),
    };
    while let Some(open) = out.find('{') {
        let close = out[open..].find('}').map(|c| open + c).ok_or("unmatched '{'")?;
        let replacement = match &out[open + 1..close] {
            "node" => node,
            "ns" | "namespace" => ns,
            other => return Err(format!("unknown substitution '{{{other}}}'")),
        };
        out.replace_range(open..=close, replacement);
    }
    if !out.starts_with('/') {
        out = join(ns, &out);
    }
    Ok(out)
}

// ---------------------------------------------------------------------------------------------
// Parameters: rcl_params_t as an ordered store, and rclcpp's node-name matching.

#[derive(Debug, Clone, Default)]
struct ParamStore {
    /// (node key as written, parameters in first-seen order), in first-seen order.
    nodes: Vec<(String, Vec<(String, ParameterValue)>)>,
}

impl ParamStore {
    fn node(&mut self, key: &str) -> usize {
        if let Some(i) = self.nodes.iter().position(|(k, _)| k == key) {
            return i;
        }
        self.nodes.push((key.to_owned(), Vec::new()));
        self.nodes.len() - 1
    }

    fn set(&mut self, node: usize, name: String, value: ParameterValue) {
        let Some((_, params)) = self.nodes.get_mut(node) else {
            return;
        };
        match params.iter_mut().find(|(n, _)| *n == name) {
            Some(slot) => slot.1 = value,
            None => params.push((name, value)),
        }
    }

    fn for_node(&self, fqn: &str) -> Vec<(String, ParameterValue)> {
        let mut out = BTreeMap::new();
        for (key, params) in &self.nodes {
            if node_key_matches(key, fqn) {
                for (name, value) in params {
                    out.insert(name.clone(), value.clone());
                }
            }
        }
        out.into_iter().collect()
    }
}

/// rclcpp `is_node_name_matched`: a leading `/` is added, then `/*` means one name and `/**`
/// any number of names (the regexes `(/\w+)` and `(/\w+)*`), the rest matches literally.
fn node_key_matches(key: &str, fqn: &str) -> bool {
    let key = if key.starts_with('/') { key.to_owned() } else { format!("/{key}") };
    let (Some(pattern), Some(name)) = (key.strip_prefix('/'), fqn.strip_prefix('/')) else {
        return false;
    };
    let pattern: Vec<&str> = pattern.split('/').collect();
    let name: Vec<&str> = name.split('/').collect();
    fn word(s: &str) -> bool {
        !s.is_empty() && s.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'_')
    }
    fn go(p: &[&str], n: &[&str]) -> bool {
        match p.split_first() {
            None => n.is_empty(),
            Some((&"**", rest)) => {
                (0..=n.len()).any(|k| n[..k].iter().all(|s| word(s)) && go(rest, &n[k..]))
            }
            Some((&"*", rest)) => n.first().is_some_and(|s| word(s)) && go(rest, &n[1..]),
            Some((lit, rest)) => n.first() == Some(lit) && go(rest, &n[1..]),
        }
    }
    go(&pattern, &name)
}

/// rcl_yaml_param_parser `_validate_name` for a node key of a parameter file.
fn validate_node_key(key: &str) -> Result<(), String> {
    if key == "/**" || key == "/*" {
        return Ok(());
    }
    let (ns, node) = match key.rfind('/') {
        Some(p) => (&key[..p], &key[p + 1..]),
        None => ("", key),
    };
    for seg in ns.split('/').skip(usize::from(ns.starts_with('/') || ns.is_empty())) {
        if seg.is_empty() {
            return Err(format!("'{key}' contains a repeated '/'"));
        }
        if seg != "*" && seg != "**" {
            validate_node_name(seg)
                .map_err(|e| format!("namespace part '{seg}' of '{key}' {e}"))?;
        }
    }
    if node != "*" && node != "**" {
        validate_node_name(node).map_err(|e| {
            if node == key {
                format!("node name '{key}' {e}")
            } else {
                format!("node name '{node}' of '{key}' {e}")
            }
        })?;
    }
    Ok(())
}

// ---------------------------------------------------------------------------------------------
// YAML: the params-file layout and rcl's scalar typing (parse.c `get_value`).

const PARAMS_KEY: &str = "ros__parameters";
const MAX_DEPTH: usize = 64;

struct YamlCtx<'s> {
    origin: &'s str,
    src: Vec<char>,
}

type Node<'a> = MarkedYaml<'a>;

impl YamlCtx<'_> {
    fn err(&self, node: &Node<'_>, message: impl Into<String>) -> RosArgsError {
        RosArgsError::Yaml {
            origin: self.origin.to_owned(),
            line: node.span.start.line(),
            message: message.into(),
        }
    }

    /// The source text of a node's span after its tag and anchor, and whether a `!!str` tag
    /// was among them. `None` for an alias.
    fn raw(&self, node: &Node<'_>) -> Option<(String, bool)> {
        let (s, e) = (node.span.start.index(), node.span.end.index());
        let raw: String = self.src.get(s..e.max(s)).unwrap_or_default().iter().collect();
        let mut rest = raw.as_str();
        let mut str_tag = false;
        loop {
            rest = rest.trim_start();
            let prop_end = rest.find(char::is_whitespace).unwrap_or(rest.len());
            if rest.starts_with('!') {
                let tag = &rest[..prop_end];
                str_tag |= tag == "!!str" || tag == "!<tag:yaml.org,2002:str>";
            } else if rest.starts_with('&') {
            } else if rest.starts_with('*') {
                return None;
            } else {
                return Some((rest.to_owned(), str_tag));
            }
            rest = &rest[prop_end..];
        }
    }

    /// A scalar's text, whether it was quoted, and whether it carried `!!str`.
    fn scalar(&self, node: &Node<'_>) -> Result<(String, bool, bool), RosArgsError> {
        let mut data = &node.data;
        if let YamlData::Tagged(_, inner) = data {
            data = &inner.data;
        }
        let alias = || self.err(node, "aliases are not supported (rcl refuses them)");
        let (raw, str_tag) = self.raw(node).ok_or_else(alias)?;
        let quoted = raw.starts_with('\'') || raw.starts_with('"');
        let text = match data {
            YamlData::Value(Scalar::String(s)) => s.to_string(),
            YamlData::Representation(s, _, _) => s.to_string(),
            YamlData::Value(_) | YamlData::BadValue if quoted => {
                raw.get(1..raw.len().saturating_sub(1)).unwrap_or_default().to_owned()
            }
            YamlData::Value(_) | YamlData::BadValue => raw,
            YamlData::Alias(_) => return Err(alias()),
            _ => return Err(self.err(node, "expected a scalar")),
        };
        Ok((text, quoted, str_tag))
    }

    fn key(&self, node: &Node<'_>) -> Result<String, RosArgsError> {
        if !is_scalar(node) {
            return Err(self.err(node, "a mapping key must be a plain name"));
        }
        let (text, _, _) = self.scalar(node)?;
        if text.is_empty() {
            return Err(self.err(node, "empty key"));
        }
        Ok(text)
    }

    fn value(&self, node: &Node<'_>) -> Result<ParameterValue, RosArgsError> {
        let (text, quoted, str_tag) = self.scalar(node)?;
        if str_tag || quoted {
            return Ok(ParameterValue::String(text));
        }
        if text.is_empty() {
            return Err(self.err(node, "no value (an empty value has no type in ROS 2)"));
        }
        Ok(typed_value(text))
    }

    fn array(&self, node: &Node<'_>, items: &[Node<'_>]) -> Result<ParameterValue, RosArgsError> {
        let Some(first) = items.first() else {
            return Err(self.err(
                node,
                "empty array: ROS 2 cannot tell its element type (rclcpp rejects it); \
                 leave the parameter out instead",
            ));
        };
        let mut values = Vec::with_capacity(items.len());
        for item in items {
            if !is_scalar(item) {
                return Err(self.err(item, "arrays may hold only scalars, not arrays or maps"));
            }
            values.push((item, self.value(item)?));
        }
        let kind = |v: &ParameterValue| match v {
            ParameterValue::Boolean(_) => "bool",
            ParameterValue::Integer(_) => "integer",
            ParameterValue::Double(_) => "double",
            _ => "string",
        };
        let first_kind = values.first().map_or("string", |(_, v)| kind(v));
        if let Some((item, v)) = values.iter().find(|(_, v)| kind(v) != first_kind) {
            return Err(self.err(
                item,
                format!(
                    "array items must all have one type: this one is a {} but the first \
                     (line {}) is a {first_kind}",
                    kind(v),
                    first.span.start.line()
                ),
            ));
        }
        let vals = values.into_iter().map(|(_, v)| v);
        Ok(match first_kind {
            "bool" => {
                ParameterValue::BooleanArray(
                    vals.filter_map(|v| {
                        if let ParameterValue::Boolean(b) = v { Some(b) } else { None }
                    })
                    .collect(),
                )
            }
            "integer" => {
                ParameterValue::IntegerArray(
                    vals.filter_map(|v| {
                        if let ParameterValue::Integer(i) = v { Some(i) } else { None }
                    })
                    .collect(),
                )
            }
            "double" => ParameterValue::DoubleArray(
                vals.filter_map(|v| if let ParameterValue::Double(d) = v { Some(d) } else { None })
                    .collect(),
            ),
            _ => ParameterValue::StringArray(
                vals.filter_map(|v| if let ParameterValue::String(s) = v { Some(s) } else { None })
                    .collect(),
            ),
        })
    }

    /// A parameter value: scalar or array of scalars.
    fn param_value(&self, node: &Node<'_>) -> Result<ParameterValue, RosArgsError> {
        match &node.data {
            YamlData::Sequence(items) => self.array(node, items),
            YamlData::Tagged(_, inner) if matches!(inner.data, YamlData::Sequence(_)) => {
                match &inner.data {
                    YamlData::Sequence(items) => self.array(node, items),
                    _ => Err(self.err(node, "expected an array")),
                }
            }
            _ if is_scalar(node) => self.value(node),
            _ => Err(self.err(node, "expected a scalar or an array of scalars")),
        }
    }

    /// Node-name level: keys nest into a node name until `ros__parameters`.
    fn nodes(
        &self,
        map: &Node<'_>,
        path: &[String],
        store: &mut ParamStore,
        depth: usize,
    ) -> Result<(), RosArgsError> {
        let Some(entries) = mapping(map) else {
            return Err(self.err(map, "expected a mapping from node names to 'ros__parameters'"));
        };
        if depth > MAX_DEPTH {
            return Err(self.err(map, "nested too deeply"));
        }
        let mut path = path.to_vec();
        for (k, v) in entries {
            let key = self.key(k)?;
            // rcl compares only the prefix (`strncmp`), so `ros__parameters_x` counts too.
            if key.starts_with(PARAMS_KEY) {
                if path.is_empty() {
                    return Err(self.err(k, "no node name before 'ros__parameters'"));
                }
                let node = join_node_path(&path);
                validate_node_key(&node).map_err(|e| self.err(k, e))?;
                let idx = store.node(&node);
                // rcl drops the node name here, so later siblings nest in the namespace only.
                path.pop();
                if mapping(v).is_none() {
                    return Err(self.err(v, format!("'{PARAMS_KEY}' of '{node}' must hold a mapping of parameter names to values")));
                }
                self.params(v, None, idx, store, depth + 1)?;
            } else if mapping(v).is_some() {
                let mut inner = path.clone();
                inner.push(key);
                self.nodes(v, &inner, store, depth + 1)?;
            } else {
                return Err(self.err(
                    v,
                    format!(
                        "'{key}' needs a mapping: a value is allowed only under '{PARAMS_KEY}'"
                    ),
                ));
            }
        }
        Ok(())
    }

    /// Parameter level: nested maps flatten with `.`.
    fn params(
        &self,
        map: &Node<'_>,
        prefix: Option<&str>,
        idx: usize,
        store: &mut ParamStore,
        depth: usize,
    ) -> Result<(), RosArgsError> {
        if depth > MAX_DEPTH {
            return Err(self.err(map, "nested too deeply"));
        }
        for (k, v) in mapping(map).unwrap_or_default() {
            let key = self.key(k)?;
            let name = match prefix {
                Some(p) => format!("{p}.{key}"),
                None => key,
            };
            match mapping(v) {
                Some(m) if m.is_empty() => {
                    return Err(self.err(
                        v,
                        format!("parameter '{name}' is an empty map, which has no value"),
                    ));
                }
                Some(_) => self.params(v, Some(&name), idx, store, depth + 1)?,
                None => {
                    let value = self.param_value(v)?;
                    store.set(idx, name, value);
                }
            }
        }
        Ok(())
    }
}

fn mapping<'n, 'a>(node: &'n Node<'a>) -> Option<Vec<(&'n Node<'a>, &'n Node<'a>)>> {
    let data = match &node.data {
        YamlData::Tagged(_, inner) => &inner.data,
        d => d,
    };
    match data {
        YamlData::Mapping(m) => Some(m.iter().collect()),
        _ => None,
    }
}

fn is_scalar(node: &Node<'_>) -> bool {
    let data = match &node.data {
        YamlData::Tagged(_, inner) => &inner.data,
        d => d,
    };
    matches!(
        data,
        YamlData::Value(_) | YamlData::Representation(..) | YamlData::BadValue | YamlData::Alias(_)
    )
}

/// rcl's `add_name_to_ns`: `/` between names unless the left side already ends with one.
fn join_node_path(path: &[String]) -> String {
    let mut out = String::new();
    for (i, name) in path.iter().enumerate() {
        if i > 0 && !out.ends_with('/') {
            out.push('/');
        }
        out.push_str(name);
    }
    out
}

fn load_params_yaml(text: &str, origin: &str, store: &mut ParamStore) -> Result<(), RosArgsError> {
    let docs = MarkedYaml::load_from_str(text).map_err(|e| RosArgsError::Yaml {
        origin: origin.to_owned(),
        line: e.marker().line(),
        message: e.info().to_owned(),
    })?;
    let ctx = YamlCtx { origin, src: text.chars().collect() };
    for doc in &docs {
        match &doc.data {
            // An empty document (a file of comments) gives nothing, as in rcl.
            YamlData::BadValue => {}
            YamlData::Value(Scalar::Null) if ctx.raw(doc).is_some_and(|(r, _)| r.is_empty()) => {}
            _ => ctx.nodes(doc, &[], store, 0)?,
        }
    }
    Ok(())
}

/// The value of `-p name:=value`: YAML, typed as in a parameter file.
fn parse_cli_value(text: &str) -> Result<ParameterValue, String> {
    let docs =
        MarkedYaml::load_from_str(text).map_err(|e| format!("invalid YAML value: {}", e.info()))?;
    let ctx = YamlCtx { origin: "", src: text.chars().collect() };
    let mut value = None;
    for doc in &docs {
        if matches!(doc.data, YamlData::BadValue) {
            continue;
        }
        if mapping(doc).is_some() {
            return Err(
                "a mapping is not a parameter value (quote the value to make it a string)".into()
            );
        }
        value = Some(ctx.param_value(doc).map_err(|e| match e {
            RosArgsError::Yaml { message, .. } => message,
            other => other.to_string(),
        })?);
    }
    value.ok_or_else(|| "no value after ':='".into())
}

/// parse.c `get_value` for an unquoted, untagged scalar: bool words, then C `strtoll(…, 0)`,
/// then C `strtod` (plus YAML's `.inf`/`.nan` spellings), else a string.
fn typed_value(text: String) -> ParameterValue {
    const TRUE: [&str; 11] =
        ["Y", "y", "yes", "Yes", "YES", "true", "True", "TRUE", "on", "On", "ON"];
    const FALSE: [&str; 11] =
        ["N", "n", "no", "No", "NO", "false", "False", "FALSE", "off", "Off", "OFF"];
    if TRUE.contains(&text.as_str()) {
        return ParameterValue::Boolean(true);
    }
    if FALSE.contains(&text.as_str()) {
        return ParameterValue::Boolean(false);
    }
    if let Some(i) = c_strtoll(&text) {
        return ParameterValue::Integer(i);
    }
    let yaml_special = match text.as_str() {
        ".nan" | ".NaN" | ".NAN" => Some(f64::NAN),
        ".inf" | ".Inf" | ".INF" | "+.inf" | "+.Inf" | "+.INF" => Some(f64::INFINITY),
        "-.inf" | "-.Inf" | "-.INF" => Some(f64::NEG_INFINITY),
        _ => None,
    };
    if let Some(d) = yaml_special.or_else(|| c_strtod(&text)) {
        return ParameterValue::Double(d);
    }
    ParameterValue::String(text)
}

fn trim_c_space(s: &str) -> &str {
    s.trim_start_matches([' ', '\t', '\n', '\u{0b}', '\u{0c}', '\r'])
}

/// C `strtoll(s, &end, 0)` that must consume the whole string without overflow.
fn c_strtoll(s: &str) -> Option<i64> {
    let t = trim_c_space(s);
    let (neg, t) = match t.as_bytes().first() {
        Some(b'-') => (true, &t[1..]),
        Some(b'+') => (false, &t[1..]),
        _ => (false, t),
    };
    let (radix, digits) = if (t.starts_with("0x") || t.starts_with("0X"))
        && t.as_bytes().get(2).is_some_and(u8::is_ascii_hexdigit)
    {
        (16, &t[2..])
    } else if t.starts_with('0') {
        (8, t)
    } else {
        (10, t)
    };
    if digits.is_empty() || !digits.chars().all(|c| c.is_digit(radix)) {
        return None;
    }
    let magnitude = u128::from_str_radix(digits, radix).ok()?;
    let value =
        if neg { -i128::try_from(magnitude).ok()? } else { i128::try_from(magnitude).ok()? };
    i64::try_from(value).ok()
}

/// C `strtod` (glibc, "C" locale) that must consume the whole string; out-of-range results
/// (ERANGE) give `None`, as rcl then keeps the text as a string.
fn c_strtod(s: &str) -> Option<f64> {
    let t = trim_c_space(s);
    let (neg, body) = match t.as_bytes().first() {
        Some(b'-') => (true, &t[1..]),
        Some(b'+') => (false, &t[1..]),
        _ => (false, t),
    };
    let lower = body.to_ascii_lowercase();
    let v = if lower == "inf" || lower == "infinity" {
        f64::INFINITY
    } else if lower == "nan" {
        f64::NAN
    } else {
        // digits [. digits] [e [sign] digits], at least one digit in the mantissa
        let b = body.as_bytes();
        let int = b.iter().take_while(|c| c.is_ascii_digit()).count();
        let mut i = int;
        let mut frac = 0;
        if b.get(i) == Some(&b'.') {
            frac = b[i + 1..].iter().take_while(|c| c.is_ascii_digit()).count();
            i += 1 + frac;
        }
        if int + frac == 0 {
            return None;
        }
        if matches!(b.get(i), Some(b'e' | b'E')) {
            let mut j = i + 1;
            if matches!(b.get(j), Some(b'+' | b'-')) {
                j += 1;
            }
            let exp =
                b.get(j..).unwrap_or_default().iter().take_while(|c| c.is_ascii_digit()).count();
            if exp > 0 {
                i = j + exp;
            }
        }
        if i != b.len() {
            return None;
        }
        let v: f64 = body.parse().ok()?;
        let nonzero_digits = body.bytes().take(int + frac + 1).any(|c| (b'1'..=b'9').contains(&c));
        if v.is_infinite() || v.is_subnormal() || (v == 0.0 && nonzero_digits) {
            return None;
        }
        v
    };
    Some(if neg { -v } else { v })
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;
    use ParameterValue as V;
    use proptest::prelude::*;

    fn args(list: &[&str]) -> Vec<String> {
        std::iter::once("densepcr").chain(list.iter().copied()).map(String::from).collect()
    }

    fn ros(list: &[&str]) -> RosArgs {
        split(args(list)).map_err(|e| e.to_string()).unwrap().1
    }

    fn fixture(name: &str) -> String {
        format!("{}/tests/fixtures/params/{name}", env!("CARGO_MANIFEST_DIR"))
    }

    fn get(params: &[(String, V)], name: &str) -> Option<V> {
        params.iter().find(|(n, _)| n == name).map(|(_, v)| v.clone())
    }

    fn yaml(text: &str, fqn: &str) -> Vec<(String, V)> {
        parse_params_yaml(text, fqn).map_err(|e| e.to_string()).unwrap()
    }

    fn yaml_err(text: &str) -> String {
        parse_params_yaml(text, "/densepcr").unwrap_err().to_string()
    }

    #[test]
    fn sections_split_like_rcl() {
        // rcl test_arguments.cpp cases (argv indices → the strings kept).
        let cases: &[(&[&str], &[&str])] = &[
            (&[], &["densepcr"]),
            (&["--ros-args", "-r", "/foo/bar:=/fiz/buz", "--", "--"], &["densepcr", "--"]),
            (&["--ros-args", "--", "arg", "--ros-args"], &["densepcr", "arg"]),
            (
                &[
                    "a",
                    "--ros-args",
                    "-p",
                    "x:=1",
                    "--",
                    "b",
                    "--ros-args",
                    "-r",
                    "c:=d",
                    "--",
                    "e",
                ],
                &["densepcr", "a", "b", "e"],
            ),
            (&["--ros-args", "--ros-args", "-p", "x:=1"], &["densepcr"]),
            // `x:=1` is no remap rule (`1` is no name), so rcl keeps it
            (
                &["-p", "x:=1", "--log-level", "debug"],
                &["densepcr", "-p", "x:=1", "--log-level", "debug"],
            ),
        ];
        for (input, kept) in cases {
            let (rest, _) = split(args(input)).unwrap();
            assert_eq!(rest, *kept, "{input:?}");
        }
        // `x:=1` outside a section is a deprecated remap rule in rcl, not a plain argument.
        let (rest, r) = split(args(&["-p", "x:=y"])).unwrap();
        assert_eq!(rest, ["densepcr", "-p"]);
        assert_eq!(r.remaps().len(), 1);
        assert!(r.warnings()[0].contains("deprecated"), "{:?}", r.warnings());
    }

    #[test]
    fn known_and_invalid_ros_args_match_rcl_tests() {
        let params_file = fixture("nav2_style.yaml");
        let known: &[&[&str]] = &[
            &["-r", "__node:=node_name"],
            &["-r", "old_name:__node:=node_name"],
            &["-r", "old_name:__node:=nodename123"],
            &["-r", "__node:=nodename123"],
            &["-r", "__ns:=/foo/bar"],
            &["-r", "__ns:=/"],
            &["-r", "_:=kq"],
            &["-r", "nodename:__ns:=/foobar"],
            &["-r", "foo:=bar"],
            &["-r", "~/foo:=~/bar"],
            &["-r", "/foo/bar:=bar"],
            &["-r", "foo:=/bar"],
            &["-r", "/foo123:=/bar123"],
            &["-r", "node:/foo123:=/bar123"],
            &["-r", "rostopic:=/foo/bar"],
            &["-r", "rosservice:=baz"],
            &["-r", "rostopic://rostopic:=rosservice"],
            &["-r", "rostopic:///rosservice:=rostopic"],
            &["-r", "rostopic:///foo/bar:=baz"],
            &["--remap", "__name:=x"],
            &["-p", "foo:=bar"],
            &["-p", "qos_overrides./foo/bar.publisher.history:=keep_last"],
            &["-p", "foo.bar:=bar"],
            &["-p", "node:foo:=bar"],
            &["-p", "fizz123:=buzz456"],
            &["--param", "a:=1"],
            &["--params-file", &params_file],
            &["--log-config-file", "file.config"],
            &["--log-level", "UNSET"],
            &["--log-level", "DEBUG"],
            &["--log-level", "INFO"],
            &["--log-level", "WARN"],
            &["--log-level", "ERROR"],
            &["--log-level", "FATAL"],
            &["--log-level", "debug"],
            &["--log-level", "Info"],
            &["--log-level", "rcl:=debug"],
            &["--log-file-name", "filename"],
            &["-e", "/enclave"],
            &["--enclave", "/enclave"],
            &["--enable-rosout-logs"],
            &["--disable-rosout-logs"],
            &["--enable-stdout-logs"],
            &["--disable-stdout-logs"],
            &["--enable-external-lib-logs"],
            &["--disable-external-lib-logs"],
        ];
        for case in known {
            let mut v = vec!["--ros-args"];
            v.extend_from_slice(case);
            assert!(split(args(&v)).is_ok(), "{case:?}: {:?}", split(args(&v)).err());
        }
        let unknown: &[&[&str]] = &[
            &["--custom-ros-arg"],
            &["__node:=node_name"],
            &["old_name:__node:=node_name"],
            &["/foo/bar:=bar"],
            &["foo:=/bar"],
            &["file_name.yaml"],
            &["--log", "foo"],
            &["--loglevel", "foo"],
            &["--logfile-name", "filename"],
            &["--log-filename", "filename"],
            &["stdout-logs"],
            &["external-lib-logs"],
        ];
        for case in unknown {
            let mut v = vec!["--ros-args"];
            v.extend_from_slice(case);
            match split(args(&v)) {
                Err(RosArgsError::UnknownArgs(list)) => assert_eq!(list[0], case[0]),
                other => panic!("{case:?}: {other:?}"),
            }
        }
        let invalid: &[&[&str]] = &[
            &["-r"],
            &["--remap"],
            &["-r", ":"],
            &["-r", "1"],
            &["-r", "~"],
            &["-r", ":="],
            &["-r", "foo:="],
            &["-r", ":=bar"],
            &["-r", "::="],
            &["-r", "1:="],
            &["-r", "~:="],
            &["-r", "__node:="],
            &["-r", "__node:=/foo/bar"],
            &["-r", "__ns:="],
            &["-r", "__ns:=foo"],
            &["-r", ":__node:=nodename"],
            &["-r", "~:__node:=nodename"],
            &["-r", "}foo:=/bar"],
            &["-r", "f oo:=/bar"],
            &["-r", "foo:=/b ar"],
            &["-r", "f{oo:=/bar"],
            &["-r", "foo:=/b}ar"],
            &["-r", "rostopic://:=rosservice"],
            &["-r", "rostopic::=rosservice"],
            &["-r", "*:=x"],
            &["-r", "a:=\\1"],
            &["-r", "__ns:=/a//b"],
            &["-p"],
            &["-p", ":="],
            &["-p", "foo:="],
            &["-p", ":=bar"],
            &["-p", ":"],
            &["-p", "1"],
            &["-p", "~"],
            &["-p", "::="],
            &["-p", "1:="],
            &["-p", "~:="],
            &["-p", "__node:="],
            &["-p", "__node:=/foo/bar"],
            &["-p", "__ns:=foo"],
            &["-p", ":__node:=nodename"],
            &["-p", "~:__node:=nodename"],
            &["-p", "}foo:=/bar"],
            &["--param", "}foo:=/bar"],
            &["-p", "f oo:=/bar"],
            &["--param", "f oo:=/bar"],
            &["-p", "a:=[1, 2.5]"],
            &["-p", "a:={b: 1}"],
            &["-p", "a:=b: c"],
            &["-p", "a:=[]"],
            &["-p", "a:=#only a comment"],
            &["-p", "a:=[1"],
            &["-e"],
            &["--enclave"],
            &["--params-file"],
            &["--log-config-file"],
            &["--log-level"],
            &["--log-level", "foo"],
            &["--log-level", ":=debug"],
            &["--log-level", "a:=loud"],
            &["--log-file-name"],
            &["--params-file", "/nonexistent/densepcr.yaml"],
        ];
        for case in invalid {
            let mut v = vec!["--ros-args"];
            v.extend_from_slice(case);
            let e = split(args(&v)).expect_err(&format!("{case:?} should be rejected"));
            assert!(!matches!(e, RosArgsError::UnknownArgs(_)), "{case:?}: {e}");
            assert!(e.to_string().contains(case[0]), "{case:?}: message names the flag: {e}");
        }
    }

    #[test]
    fn error_messages_are_specific() {
        let e = split(args(&["--ros-args", "--bogus", "-x"])).unwrap_err().to_string();
        assert!(e.contains("'--bogus', '-x'") && e.contains("--remap"), "{e}");
        let e = split(args(&["--ros-args", "-r"])).unwrap_err().to_string();
        assert!(e.contains("'-r'") && e.contains("remap rule"), "{e}");
        let e = split(args(&["--ros-args", "-r", "__ns:=foo"])).unwrap_err().to_string();
        assert!(e.contains("__ns:=foo") && e.contains("start with '/'"), "{e}");
        let e = split(args(&["--ros-args", "-p", "a:=[1, 2.5]"])).unwrap_err().to_string();
        assert!(e.contains("one type"), "{e}");
        let bad = fixture("bad_mixed_array.yaml");
        let e = split(args(&["--ros-args", "--params-file", &bad])).unwrap_err().to_string();
        assert!(e.starts_with(&format!("{bad}:6:")), "{e}");
    }

    #[test]
    fn node_name_and_namespace_remaps() {
        let r = ros(&["--ros-args", "-r", "__ns:=/robot", "-r", "__node:=pcr"]);
        assert_eq!(r.resolve_node("/", "densepcr").unwrap(), ("/robot".into(), "pcr".into()));
        // The first matching rule wins; a node prefix must match the original name.
        let r = ros(&["--ros-args", "-r", "other:__node:=x", "-r", "__name:=y", "-r", "__node:=z"]);
        assert_eq!(r.resolve_node("/", "densepcr").unwrap().1, "y");
        let r = ros(&["--ros-args", "-r", "densepcr:__ns:=/a", "-r", "__ns:=/b"]);
        assert_eq!(r.resolve_node("/", "densepcr").unwrap().0, "/a");
        assert_eq!(r.resolve_node("/", "other").unwrap().0, "/b");
        assert_eq!(ros(&[]).resolve_node("", "densepcr").unwrap().0, "/");
        // rcl accepts a trailing '/' in the rule, but the node cannot be created with it.
        let r = ros(&["--ros-args", "-r", "__ns:=/a/"]);
        assert!(matches!(r.resolve_node("/", "densepcr"), Err(RosArgsError::InvalidName { .. })));
    }

    #[test]
    fn topic_remaps_follow_rcl_expansion() {
        let r = ros(&[
            "--ros-args",
            "-r",
            "image:=/camera/color/image_raw",
            "-r",
            "other:points:=/nope",
            "-r",
            "densepcr:~/points_1024:=coarse",
            "-r",
            "/diagnostics:=/diag",
            "-r",
            "rosservice://~/get_parameters:=/params",
        ]);
        let t = |name: &str, ns: &str| r.resolve_topic(name, ns, "densepcr").unwrap();
        assert_eq!(t("image", "/"), "/camera/color/image_raw");
        assert_eq!(t("/image", "/"), "/camera/color/image_raw");
        // the rule's `image` expands in the node's namespace: /robot/image there…
        assert_eq!(t("image", "/robot"), "/camera/color/image_raw");
        assert_eq!(t("/image", "/robot"), "/image"); // …so /image no longer matches
        assert_eq!(t("~/points_1024", "/"), "/coarse");
        assert_eq!(t("~/points_1024", "/robot"), "/robot/coarse");
        assert_eq!(t("~/points_4096", "/robot"), "/robot/densepcr/points_4096");
        assert_eq!(t("points", "/"), "/points");
        assert_eq!(t("diagnostics", "/"), "/diag");
        assert_eq!(t("~", "/robot"), "/robot/densepcr");
        assert_eq!(t("{node}/x", "/"), "/densepcr/x");
        // service-only rules leave topics alone and vice versa
        assert_eq!(t("~/get_parameters", "/"), "/densepcr/get_parameters");
        assert_eq!(r.resolve_service("~/get_parameters", "/", "densepcr").unwrap(), "/params");
        assert_eq!(r.resolve_service("image", "/", "densepcr").unwrap(), "/camera/color/image_raw");
        for bad in ["", "1a", "a/", "a//b", "a~", "~a", "a b", "{x}", "a/{node"] {
            assert!(r.resolve_topic(bad, "/", "densepcr").is_err(), "{bad:?}");
        }
    }

    #[test]
    fn log_levels() {
        let r = ros(&["--ros-args", "--log-level", "WARN", "--log-level", "debug"]);
        assert_eq!(r.log_level(), Some(Severity::Debug));
        assert_eq!(
            r.log_level().and_then(Severity::to_log_level),
            Some(ros2_client::ros2::LogLevel::Debug)
        );
        let r = ros(&[
            "--ros-args",
            "--log-level",
            "densepcr:=Error",
            "--log-level",
            "rcl.x:=info",
            "--log-level",
            "densepcr:=fatal",
        ]);
        assert_eq!(r.log_level(), None);
        assert_eq!(
            r.logger_levels(),
            &[("densepcr".into(), Severity::Fatal), ("rcl.x".into(), Severity::Info)]
        );
        let r = ros(&["--ros-args", "--log-level", "unset"]);
        assert_eq!(r.log_level().and_then(Severity::to_log_level), None);
    }

    #[test]
    fn recorded_flags() {
        let r = ros(&[
            "--ros-args",
            "-e",
            "/sros/enclave",
            "--disable-rosout-logs",
            "--enable-stdout-logs",
            "--disable-stdout-logs",
            "--log-config-file",
            "log.cfg",
            "--log-file-name",
            "pcr",
            "--disable-external-lib-logs",
        ]);
        assert_eq!(r.enclave(), Some("/sros/enclave"));
        assert_eq!(r.rosout_logs(), Some(false));
        assert_eq!(r.stdout_logs(), Some(false));
        assert_eq!(r.external_lib_logs(), Some(false));
        assert_eq!(r.log_config_file(), Some(Path::new("log.cfg")));
        assert_eq!(r.log_file_name(), Some("pcr"));
    }

    #[test]
    fn cli_values_are_typed_by_rcls_yaml_rule() {
        let cases: &[(&str, V)] = &[
            ("true", V::Boolean(true)),
            ("yes", V::Boolean(true)),
            ("On", V::Boolean(true)),
            ("y", V::Boolean(true)),
            ("FALSE", V::Boolean(false)),
            ("off", V::Boolean(false)),
            ("tRUE", V::String("tRUE".into())),
            ("42", V::Integer(42)),
            ("-7", V::Integer(-7)),
            ("+7", V::Integer(7)),
            ("0x1F", V::Integer(31)),
            ("010", V::Integer(8)), // strtoll base 0: octal
            ("08", V::Double(8.0)), // not octal, but strtod takes it
            ("9223372036854775807", V::Integer(i64::MAX)),
            ("-9223372036854775808", V::Integer(i64::MIN)),
            ("9223372036854775808", V::Double(9_223_372_036_854_775_808.0)),
            ("0.5", V::Double(0.5)),
            (".5", V::Double(0.5)),
            ("1.", V::Double(1.0)),
            ("1e3", V::Double(1000.0)),
            ("-2.5E-1", V::Double(-0.25)),
            (".inf", V::Double(f64::INFINITY)),
            ("-.Inf", V::Double(f64::NEG_INFINITY)),
            ("inf", V::Double(f64::INFINITY)),
            ("-Infinity", V::Double(f64::NEG_INFINITY)),
            ("1e400", V::String("1e400".into())), // ERANGE
            ("1e-400", V::String("1e-400".into())),
            ("0o17", V::String("0o17".into())),
            ("1_000", V::String("1_000".into())),
            ("5e", V::String("5e".into())),
            ("hello world", V::String("hello world".into())),
            ("/camera/image", V::String("/camera/image".into())),
            ("~", V::String("~".into())),
            ("null", V::String("null".into())),
            ("'42'", V::String("42".into())),
            ("\"true\"", V::String("true".into())),
            ("''", V::String(String::new())),
            ("!!str 42", V::String("42".into())),
            ("!!float 5", V::Integer(5)), // rcl looks only for !!str
            ("[1, 2, 3]", V::IntegerArray(vec![1, 2, 3])),
            ("[1.5, 2.0]", V::DoubleArray(vec![1.5, 2.0])),
            ("[true, no]", V::BooleanArray(vec![true, false])),
            ("[a, 'b', \"1\"]", V::StringArray(vec!["a".into(), "b".into(), "1".into()])),
        ];
        for (text, want) in cases {
            let arg = format!("x:={text}");
            let r = ros(&["--ros-args", "-p", &arg]);
            let got = get(&r.parameters_for("/densepcr"), "x");
            match (&got, want) {
                (Some(V::Double(a)), V::Double(b)) if a.is_nan() && b.is_nan() => {}
                _ => assert_eq!(got.as_ref(), Some(want), "-p {arg}"),
            }
        }
        let r = ros(&["--ros-args", "-p", "x:=.nan"]);
        assert!(
            matches!(get(&r.parameters_for("/densepcr"), "x"), Some(V::Double(d)) if d.is_nan())
        );
    }

    #[test]
    fn cli_node_prefix_is_a_root_node_name() {
        // rclcpp prefixes '/' to the key, so `densepcr:` matches /densepcr only.
        let r = ros(&["--ros-args", "-p", "densepcr:a:=1", "-p", "b:=2", "-p", "other:c:=3"]);
        let root = r.parameters_for("/densepcr");
        assert_eq!(root, vec![("a".into(), V::Integer(1)), ("b".into(), V::Integer(2))]);
        let in_ns = r.parameters_for("/robot/densepcr");
        assert_eq!(in_ns, vec![("b".into(), V::Integer(2))]);
    }

    #[test]
    fn nav2_style_file() {
        let path = fixture("nav2_style.yaml");
        let r = ros(&["--ros-args", "--params-file", &path]);
        assert_eq!(r.params_files(), &[PathBuf::from(&path)]);
        let p = r.parameters_for("/densepcr");
        let want: &[(&str, V)] = &[
            ("use_sim_time", V::Boolean(false)),
            ("checkpoint", V::String("/opt/densepcr/model.safetensors".into())),
            ("image_transport", V::String("compressed".into())),
            ("image_reliability", V::String("best_effort".into())),
            ("frame_id", V::String("camera_optical_frame".into())),
            ("levels", V::IntegerArray(vec![1024, 4096, 16384])),
            ("iceoryx2", V::Boolean(true)),
            ("record", V::String(String::new())),
            ("roi.enabled", V::Boolean(true)),
            ("roi.margin", V::Double(0.1)),
            ("roi.min_size", V::Integer(32)),
            ("transform.apply", V::Boolean(false)),
            ("transform.rotation_rpy", V::DoubleArray(vec![0.0, 0.0, 1.25])),
            ("transform.translation", V::DoubleArray(vec![0.0, 0.0, 0.0])),
            ("qos_overrides./densepcr/points_1024.publisher.depth", V::Integer(5)),
            ("labels", V::StringArray(vec!["chair".into(), "table".into(), "true".into()])),
            ("one_level", V::Integer(1)),
        ];
        for (name, v) in want {
            assert_eq!(get(&p, name).as_ref(), Some(v), "{name}");
        }
        assert_eq!(p.len(), want.len(), "{p:?}");
        // In /robot: the `/**` part and the /robot/densepcr entry, not /densepcr.
        let p = r.parameters_for("/robot/densepcr");
        assert_eq!(get(&p, "frame_id"), Some(V::String("robot_camera".into())));
        assert_eq!(get(&p, "image_transport"), Some(V::String("raw".into())));
        assert_eq!(get(&p, "checkpoint"), None);
        assert_eq!(get(&p, "use_sim_time"), Some(V::Boolean(false)));
        // `/*` is one level only: the controller entry is for /controller_server.
        assert_eq!(
            get(&r.parameters_for("/controller_server"), "controller_frequency"),
            Some(V::Double(20.0))
        );
        assert_eq!(get(&r.parameters_for("/a/controller_server"), "controller_frequency"), None);
        assert_eq!(get(&r.parameters_for("/x"), "one_level"), Some(V::Integer(1)));
        assert_eq!(get(&r.parameters_for("/a/x"), "one_level"), None);
    }

    #[test]
    fn precedence_is_command_line_order_by_node_entry() {
        let base = fixture("nav2_style.yaml");
        let over = fixture("override.yaml");
        // A later file overrides; `-p` after it overrides both, and a `-p` before a file loses.
        let r = ros(&[
            "--ros-args",
            "-p",
            "iceoryx2:=false",
            "--params-file",
            &base,
            "--params-file",
            &over,
            "-p",
            "use_sim_time:=true",
            "-p",
            "densepcr:record:=/tmp/run.mcap",
        ]);
        let p = r.parameters_for("/densepcr");
        assert_eq!(get(&p, "frame_id"), Some(V::String("override_frame".into())));
        assert_eq!(get(&p, "record"), Some(V::String("/tmp/run.mcap".into())));
        assert_eq!(get(&p, "use_sim_time"), Some(V::Boolean(true)));
        assert_eq!(get(&p, "iceoryx2"), Some(V::Boolean(true)));
        // A different type replaces the old value (rcl would keep the integer; see module docs).
        assert_eq!(get(&p, "roi.min_size"), Some(V::Double(48.5)));
        // rclcpp applies matching entries in first-seen order: `/**` (seen first) then
        // `densepcr`, so a node-specific file value beats a later `-p` (that goes to `/**`).
        let r = ros(&["--ros-args", "--params-file", &base, "-p", "image_transport:=raw"]);
        assert_eq!(
            get(&r.parameters_for("/densepcr"), "image_transport"),
            Some(V::String("compressed".into()))
        );
        let r = ros(&["--ros-args", "--params-file", &base, "-p", "densepcr:image_transport:=raw"]);
        assert_eq!(
            get(&r.parameters_for("/densepcr"), "image_transport"),
            Some(V::String("raw".into()))
        );
    }

    #[test]
    fn yaml_layouts() {
        // nested namespace keys, `/ns/node`, bare `node`, `ns/` ending with a slash
        let text = "robot:\n  densepcr:\n    ros__parameters:\n      a: 1\n  other:\n    ros__parameters:\n      b: 2\n\
                    /x/densepcr:\n  ros__parameters: {c: 3}\n/y/:\n  densepcr:\n    ros__parameters: {d: 4}\n";
        assert_eq!(yaml(text, "/robot/densepcr"), vec![("a".into(), V::Integer(1))]);
        assert_eq!(yaml(text, "/robot/other"), vec![("b".into(), V::Integer(2))]);
        assert_eq!(yaml(text, "/x/densepcr"), vec![("c".into(), V::Integer(3))]);
        assert_eq!(yaml(text, "/y/densepcr"), vec![("d".into(), V::Integer(4))]);
        assert!(yaml(text, "/densepcr").is_empty());
        // wildcards inside a path
        let text =
            "/**/densepcr:\n  ros__parameters: {a: 1}\n/robot/*:\n  ros__parameters: {b: 2}\n";
        assert_eq!(yaml(text, "/densepcr").len(), 1);
        assert_eq!(yaml(text, "/a/b/densepcr").len(), 1);
        assert_eq!(yaml(text, "/robot/densepcr").len(), 2);
        assert_eq!(yaml(text, "/robot/x/densepcr").len(), 1);
        // multiple documents merge, comments-only files are empty
        let text =
            "/**:\n  ros__parameters: {a: 1}\n---\n/**:\n  ros__parameters: {a: 2, b: 'x'}\n";
        assert_eq!(
            yaml(text, "/densepcr"),
            vec![("a".into(), V::Integer(2)), ("b".into(), V::String("x".into()))]
        );
        assert!(yaml("# nothing\n", "/densepcr").is_empty());
        assert!(yaml("", "/densepcr").is_empty());
        // block scalars are typed like plain ones, after YAML folding
        let text = "/**:\n  ros__parameters:\n    a: |\n      5\n    b: >-\n      5\n    c: multi\n      line\n";
        let p = yaml(text, "/densepcr");
        assert_eq!(get(&p, "a"), Some(V::String("5\n".into())));
        assert_eq!(get(&p, "b"), Some(V::Integer(5)));
        assert_eq!(get(&p, "c"), Some(V::String("multi line".into())));
        // an anchor is fine, keys of other types are their text
        let p = yaml("/**:\n  ros__parameters:\n    a: &k 3\n    1: x\n    true: z\n", "/densepcr");
        assert_eq!(
            p,
            vec![
                ("1".into(), V::String("x".into())),
                ("a".into(), V::Integer(3)),
                ("true".into(), V::String("z".into()))
            ]
        );
    }

    #[test]
    fn yaml_errors_name_the_line() {
        let cases: &[(&str, &str)] = &[
            ("/**:\n  ros__parameters:\n    a:\n", "<yaml>:3: no value"),
            (
                "/**:\n  ros__parameters:\n    a: [1, 2.5]\n",
                "<yaml>:3: array items must all have one type",
            ),
            ("/**:\n  ros__parameters:\n    a: []\n", "<yaml>:3: empty array"),
            ("/**:\n  ros__parameters:\n    a: {}\n", "<yaml>:3: parameter 'a' is an empty map"),
            ("/**:\n  ros__parameters:\n    a: [[1]]\n", "<yaml>:3: arrays may hold only scalars"),
            ("/**:\n  ros__parameters:\n    a: &x 1\n    b: *x\n", "<yaml>:4: aliases"),
            ("ros__parameters:\n  a: 1\n", "<yaml>:1: no node name"),
            ("/**:\n  a: 1\n", "<yaml>:2: 'a' needs a mapping"),
            (
                "/**:\n  ros__parameters: 5\n",
                "<yaml>:2: 'ros__parameters' of '/**' must hold a mapping",
            ),
            ("1node:\n  ros__parameters: {a: 1}\n", "<yaml>:2: node name '1node' must not start"),
            ("/a//b:\n  ros__parameters: {a: 1}\n", "<yaml>:2: '/a//b' contains a repeated '/'"),
            ("- a\n", "<yaml>:1: expected a mapping"),
            ("/**:\n  ros__parameters:\n    a: [1\n", "<yaml>:"),
            ("/**:\n  ros__parameters:\n    a: 1\n    a: 2\n", "<yaml>:4: duplicated key"),
        ];
        for (text, want) in cases {
            let e = yaml_err(text);
            assert!(e.starts_with(want), "{text:?}: got {e:?}, want {want:?}");
        }
    }

    #[test]
    fn lexer_matches_rcl() {
        use Lexeme as L;
        let cases: &[(&str, L, usize)] = &[
            ("", L::Eof, 0),
            ("foo", L::Token, 3),
            ("foo_bar", L::Token, 7),
            ("foo__bar", L::Token, 4),
            ("_foo", L::Token, 4),
            ("_", L::Token, 1),
            ("__ns", L::Ns, 4),
            ("__node", L::Node, 6),
            ("__name", L::Node, 6),
            ("__nx", L::None, 4),
            ("rostopic://", L::UrlTopic, 11),
            ("rostopic:/", L::Token, 8),
            ("rostopic", L::Token, 8),
            ("rosservice://", L::UrlService, 13),
            ("~/", L::TildeSlash, 2),
            ("~", L::None, 1),
            (":=", L::Separator, 2),
            (":", L::Colon, 1),
            ("*", L::WildOne, 1),
            ("**", L::WildMulti, 2),
            ("\\3", L::Backref, 2),
            ("1", L::None, 1),
            ("é", L::None, 1),
            (".", L::Dot, 1),
            ("/", L::ForwardSlash, 1),
        ];
        for (text, lexeme, len) in cases {
            assert_eq!(analyze(text.as_bytes()), (*lexeme, *len), "{text:?}");
        }
    }

    #[test]
    fn strtod_and_strtoll_edges() {
        assert_eq!(c_strtoll("  12"), Some(12));
        assert_eq!(c_strtoll("0x"), None);
        assert_eq!(c_strtoll("-0x10"), Some(-16));
        assert_eq!(c_strtoll("0"), Some(0));
        assert_eq!(c_strtoll("-"), None);
        assert_eq!(c_strtod("1e"), None);
        assert_eq!(c_strtod("1e+"), None);
        assert_eq!(c_strtod("nan").map(f64::is_nan), Some(true));
        assert_eq!(c_strtod("0.0"), Some(0.0));
        assert_eq!(c_strtod("."), None);
    }

    proptest! {
        #[test]
        fn parse_params_yaml_never_panics(text in any::<String>()) {
            let _ = parse_params_yaml(&text, "/densepcr");
        }

        #[test]
        fn yamlish_text_never_panics(text in "[a-z_/*:&!'\"#\\-\\[\\]{}, .0-9~\n|>]{0,80}") {
            let _ = parse_params_yaml(&text, "/densepcr");
            let framed = format!("/**:\n  ros__parameters:\n    {}", text.replace('\n', "\n    "));
            let _ = parse_params_yaml(&framed, "/ns/densepcr");
        }

        #[test]
        fn split_never_panics(argv in proptest::collection::vec("[-a-z_:=/~*{}.\\\\ 0-9é]{0,12}", 0..8)) {
            let mut v = vec!["densepcr".to_owned(), "--ros-args".to_owned()];
            v.extend(argv);
            if let Ok((_, r)) = split(v) {
                let _ = r.resolve_node("/", "densepcr");
                let _ = r.resolve_topic("~/points", "/", "densepcr");
                let _ = r.parameters_for("/densepcr");
            }
        }

        #[test]
        fn cli_integers_round_trip(i in any::<i64>()) {
            let arg = format!("x:={i}");
            let r = split(args(&["--ros-args", "-p", &arg])).unwrap().1;
            prop_assert_eq!(get(&r.parameters_for("/densepcr"), "x"), Some(V::Integer(i)));
        }
    }
}
