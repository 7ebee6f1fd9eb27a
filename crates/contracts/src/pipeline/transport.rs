//! `[transport]`, `[transport.zenoh]`, `[transport.lcm]`: how remote worlds
//! and executors are reached.

use std::path::PathBuf;

use super::read_kind;
use crate::document::Node;
use crate::error::{ContractsError, PipelineDiagnostic};
use crate::reader::{Result, TableReader, string_array};
use crate::source::Located;

pub(super) const TABLE: &str = "[transport]";
pub(super) const KEYS: &[&str] = &["kind", "zenoh", "lcm"];
const KINDS: &[&str] = &["local", "zenoh", "lcm"];
pub(super) const ZENOH_TABLE: &str = "[transport.zenoh]";
pub(super) const ZENOH_KEYS: &[&str] = &["listen", "connect", "config_file"];
pub(super) const LCM_TABLE: &str = "[transport.lcm]";
pub(super) const LCM_KEYS: &[&str] = &["url"];

/// `[transport]`: how components in other processes are reached.
#[derive(Debug, Clone, PartialEq)]
pub enum TransportSection {
    /// Everything in one process.
    Local,
    Zenoh {
        /// Endpoints to listen on, e.g. `tcp/127.0.0.1:7447`.
        listen: Vec<String>,
        /// Endpoints to connect to.
        connect: Vec<String>,
        /// A Zenoh JSON5 configuration file, applied before `listen`/`connect`.
        config_file: Option<Located<PathBuf>>,
    },
    Lcm {
        /// LCM provider URL, e.g. `udpm://239.255.76.67:7667?ttl=0` or `memq://`.
        url: Located<String>,
    },
}

impl TransportSection {
    pub fn kind(&self) -> &'static str {
        match self {
            TransportSection::Local => "local",
            TransportSection::Zenoh { .. } => "zenoh",
            TransportSection::Lcm { .. } => "lcm",
        }
    }
}

pub(super) fn read(node: &Node) -> Result<TransportSection> {
    let t = TableReader::new(node, TABLE, KEYS)?;
    let kind = read_kind(&t, KINDS)?;
    for section in ["zenoh", "lcm"] {
        if let Some(at) = t.key_at(section)
            && kind.value != section
        {
            return Err(ContractsError::at(
                at,
                format!(
                    "[transport.{section}] is given, but [transport] kind = \"{}\"",
                    kind.value
                ),
            ));
        }
    }
    Ok(match kind.value.as_str() {
        "zenoh" => {
            let Some(zenoh) = t.get("zenoh") else {
                return Err(t.missing("zenoh"));
            };
            let z = TableReader::new(zenoh, ZENOH_TABLE, ZENOH_KEYS)?;
            let endpoints = |key: &str| -> Result<Vec<String>> {
                let Some((items, _)) = z.opt_array(key)? else {
                    return Ok(Vec::new());
                };
                string_array(items, &z.field(key))?
                    .into_iter()
                    .map(|e| check_endpoint(e, &z.field(key)))
                    .collect()
            };
            let listen = endpoints("listen")?;
            let connect = endpoints("connect")?;
            let config_file = z.opt_path("config_file")?;
            if listen.is_empty() && connect.is_empty() && config_file.is_none() {
                return Err(ContractsError::at(
                    &zenoh.at.narrowed(0..0),
                    "[transport.zenoh] gives no `listen`, `connect` or `config_file`: a session with multicast scouting off would reach nobody",
                ));
            }
            TransportSection::Zenoh {
                listen,
                connect,
                config_file,
            }
        }
        "lcm" => {
            let Some(lcm) = t.get("lcm") else {
                return Err(t.missing("lcm"));
            };
            let l = TableReader::new(lcm, LCM_TABLE, LCM_KEYS)?;
            let url = l.string("url")?;
            let scheme = url.value.split_once("://").map(|(s, _)| s);
            if !matches!(scheme, Some("udpm" | "memq" | "file" | "tcpq")) {
                return Err(PipelineDiagnostic::new(
                    url.at.clone(),
                    format!(
                        "`url` in [transport.lcm] is not an LCM provider URL: `{}`",
                        url.value
                    ),
                )
                .with_help("LCM URLs look like `udpm://239.255.76.67:7667?ttl=0` or `memq://`")
                .into());
            }
            TransportSection::Lcm { url }
        }
        _ => TransportSection::Local,
    })
}

/// A Zenoh endpoint is `<protocol>/<address>`, e.g. `tcp/127.0.0.1:7447`.
fn check_endpoint(endpoint: Located<String>, field: &str) -> Result<String> {
    match endpoint.value.split_once('/') {
        Some((protocol, address))
            if !protocol.is_empty()
                && !address.is_empty()
                && protocol.bytes().all(|b| b.is_ascii_alphanumeric()) =>
        {
            Ok(endpoint.value)
        }
        _ => Err(PipelineDiagnostic::new(
            endpoint.at.clone(),
            format!("{field}: `{}` is not a Zenoh endpoint", endpoint.value),
        )
        .with_help("endpoints are `<protocol>/<address>`, e.g. `tcp/127.0.0.1:7447`")
        .into()),
    }
}
