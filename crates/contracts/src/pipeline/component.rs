//! What `[world]` and `[executor]` share: where the component comes from
//! (built in, a plugin library, or served over a transport) and its free
//! `config` table.

use std::path::PathBuf;

use crate::document::{Node, Value};
use crate::error::{ContractsError, PipelineDiagnostic};
use crate::reader::{self, Result, TableReader};
use crate::source::Located;

/// Where an executor or a world comes from.
#[derive(Debug, Clone, PartialEq)]
pub enum ComponentSource {
    /// A built-in executor linked into the binary, by registry name.
    Builtin { name: Located<String> },
    /// A shared library implementing the C ABI.
    Plugin {
        path: Located<PathBuf>,
        /// Expected SHA-256 of the library, lowercase hex.
        sha256: Option<Located<String>>,
    },
    /// An executor (world) served over the transport under
    /// `pvla/executor/<name>` (`pvla/world/<name>`).
    Remote {
        key: Located<String>,
        timeout_ms: u64,
    },
}

/// Prefix of a remote executor's key expression.
pub const REMOTE_EXECUTOR_PREFIX: &str = "pvla/executor/";
/// Prefix of a remote world's key expression.
pub const REMOTE_WORLD_PREFIX: &str = "pvla/world/";
/// How long a remote call may take when `timeout_ms` is not given.
pub const DEFAULT_REMOTE_TIMEOUT_MS: u64 = 10_000;

/// The keys `[world]` and `[executor]` share; `[executor]` adds
/// `collision` and `max_calls`.
pub(super) const COMPONENT_KEYS: [&str; 6] = [
    "builtin",
    "plugin",
    "sha256",
    "remote",
    "timeout_ms",
    "config",
];

/// The source and config of `[executor]` or `[world]` (`what`: `executor`
/// or `world`), whose keys `t` has checked.
pub(super) fn read(
    node: &Node,
    t: &TableReader,
    what: &str,
    prefix: &str,
) -> Result<(ComponentSource, serde_json::Value)> {
    let given: Vec<&str> = ["builtin", "plugin", "remote"]
        .into_iter()
        .filter(|k| t.has(k))
        .collect();
    let source = match given[..] {
        ["builtin"] => {
            let name = t.string("builtin")?;
            if name.value.trim().is_empty() {
                return Err(ContractsError::at(
                    &name.at,
                    format!("`builtin` in [{what}] must not be empty"),
                ));
            }
            ComponentSource::Builtin { name }
        }
        ["plugin"] => {
            let sha256 = t.opt_string("sha256")?;
            if let Some(sha) = &sha256
                && !(sha.value.len() == 64 && sha.value.bytes().all(|b| b.is_ascii_hexdigit()))
            {
                return Err(ContractsError::at(
                    &sha.at,
                    format!(
                        "`sha256` in [{what}] must be 64 hexadecimal digits, got `{}`",
                        sha.value
                    ),
                ));
            }
            ComponentSource::Plugin {
                path: t.path("plugin")?,
                sha256: sha256.map(|s| Located::new(s.value.to_ascii_lowercase(), s.at)),
            }
        }
        ["remote"] => {
            let key = t.string("remote")?;
            let name = key.value.strip_prefix(prefix).unwrap_or("");
            if name.is_empty() || name.contains(['*', '$', '?', '#', '/']) {
                return Err(PipelineDiagnostic::new(
                    key.at.clone(),
                    format!(
                        "`remote` in [{what}] must be `{prefix}<name>` with a plain name, got `{}`",
                        key.value
                    ),
                )
                .into());
            }
            let timeout_ms = match t.get("timeout_ms") {
                Some(n) => {
                    let v = reader::as_integer(n, &t.field("timeout_ms"))?;
                    u64::try_from(v.value)
                        .ok()
                        .filter(|&ms| ms > 0)
                        .ok_or_else(|| {
                            ContractsError::at(
                                &v.at,
                                format!(
                                    "`timeout_ms` in [{what}] must be positive, got {}",
                                    v.value
                                ),
                            )
                        })?
                }
                None => DEFAULT_REMOTE_TIMEOUT_MS,
            };
            ComponentSource::Remote { key, timeout_ms }
        }
        [] => {
            return Err(PipelineDiagnostic::new(
                node.at.clone(),
                format!("[{what}] names no {what}"),
            )
            .with_help(format!("give one of `builtin = \"name\"`, `plugin = \"path\"` or `remote = \"{prefix}<name>\"`"))
            .into());
        }
        _ => {
            let second = t.key_at(given[1]).unwrap_or(&node.at);
            return Err(ContractsError::at(
                second,
                format!(
                    "[{what}] gives both `{}` and `{}`: give exactly one",
                    given[0], given[1]
                ),
            ));
        }
    };
    // Settings of one source are errors on another, rather than ignored.
    for (key, belongs) in [("sha256", "plugin"), ("timeout_ms", "remote")] {
        if let Some(at) = t.key_at(key)
            && !t.has(belongs)
        {
            return Err(ContractsError::at(
                at,
                format!("`{key}` in [{what}] applies only to a `{belongs}` {what}"),
            ));
        }
    }
    let config = match t.get("config") {
        Some(
            n @ Node {
                value: Value::Table(_),
                ..
            },
        ) => to_json(n, what)?,
        Some(n) => {
            return Err(reader::type_error(
                n,
                &format!("`config` in [{what}] must be a table"),
            ));
        }
        None => serde_json::Value::Object(Default::default()),
    };
    Ok((source, config))
}

/// A TOML value as JSON, for the free `config` table of `[{what}]`.
fn to_json(node: &Node, what: &str) -> Result<serde_json::Value> {
    Ok(match &node.value {
        Value::String(s) | Value::Datetime(s) => serde_json::Value::String(s.clone()),
        Value::Integer(i) => serde_json::Value::from(*i),
        Value::Float(f) => serde_json::Number::from_f64(*f)
            .map(serde_json::Value::Number)
            .ok_or_else(|| {
                ContractsError::at(
                    &node.at,
                    format!(
                        "{f} in the `config` of [{what}] cannot be passed to the {what}: \
                         JSON has no NaN or infinity"
                    ),
                )
            })?,
        Value::Boolean(b) => serde_json::Value::Bool(*b),
        Value::Array(items) => serde_json::Value::Array(
            items
                .iter()
                .map(|i| to_json(i, what))
                .collect::<Result<_>>()?,
        ),
        Value::Table(t) => serde_json::Value::Object(
            t.entries
                .iter()
                .map(|(k, e)| Ok((k.clone(), to_json(&e.node, what)?)))
                .collect::<Result<_>>()?,
        ),
    })
}
