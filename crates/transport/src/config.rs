//! Transport settings: the pipeline's `[transport]` table.
//!
//! ```toml
//! [transport]
//! kind = "zenoh"                  # or "lcm"
//!
//! [transport.zenoh]
//! listen = ["tcp/127.0.0.1:7447"]
//! connect = ["tcp/10.0.0.2:7447"]
//! # config_file = "zenoh.json5"   # a Zenoh config file; listen/connect above override its endpoints
//!
//! [transport.lcm]
//! url = "udpm://239.255.76.67:7667?ttl=0"
//! ```
//!
//! The pipeline file is read and checked by `pvla-contracts`
//! (`pvla_contracts::TransportSection`); `pvla_runner::episode::transport_config`
//! turns that into these settings, so this crate needs nothing of the TOML
//! front-end. `multicast_scouting` exists only here, for
//! programs that opt in explicitly; pipelines always run with it off.

use std::path::PathBuf;

use serde::{Deserialize, Serialize};

/// Which backend a pipeline uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Backend {
    #[default]
    Zenoh,
    Lcm,
}

/// The whole `[transport]` table.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TransportConfig {
    #[serde(default)]
    pub kind: Backend,
    #[serde(default)]
    pub zenoh: ZenohConfig,
    #[serde(default)]
    pub lcm: LcmConfig,
}

/// `[transport.zenoh]`: a Zenoh peer with explicit endpoints.
///
/// The session is always in peer mode. Without a `config` file it listens
/// only on `listen` (nothing when empty, rather than Zenoh's default of every
/// interface) and connects to `connect`. With a `config_file`, that file is
/// the base and non-empty `listen` / `connect` replace its endpoints.
/// Multicast scouting is off unless `multicast_scouting = true`, whatever the
/// file says, so no process joins a multicast group by accident.
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ZenohConfig {
    /// Endpoints to listen on, e.g. `"tcp/127.0.0.1:7447"`.
    #[serde(default)]
    pub listen: Vec<String>,
    /// Endpoints of peers to connect to.
    #[serde(default)]
    pub connect: Vec<String>,
    /// A Zenoh JSON5 config file to start from.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub config_file: Option<PathBuf>,
    /// Turn on multicast scouting (224.0.0.224:7446).
    #[serde(default)]
    pub multicast_scouting: bool,
}

/// LCM's default multicast URL (TTL 0: never leaves the host).
pub const DEFAULT_LCM_URL: &str = "udpm://239.255.76.67:7667?ttl=0";

/// `[transport.lcm]`: the liblcm provider URL (`udpm://`, `memq://`, `file://`).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LcmConfig {
    #[serde(default = "default_lcm_url")]
    pub url: String,
}

impl Default for LcmConfig {
    fn default() -> Self {
        LcmConfig {
            url: default_lcm_url(),
        }
    }
}

fn default_lcm_url() -> String {
    DEFAULT_LCM_URL.to_string()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unknown_keys_are_rejected() {
        let err =
            serde_json::from_str::<TransportConfig>(r#"{"kind": "zenoh", "zenoh": {"listn": []}}"#)
                .unwrap_err();
        assert!(err.to_string().contains("listn"), "{err}");
    }
}
