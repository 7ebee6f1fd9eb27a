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
//! ([`pvla_contracts::Transport`]); [`TransportConfig::from_pipeline`] turns
//! that into these settings. `multicast_scouting` exists only here, for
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

impl TransportConfig {
    /// The settings of a pipeline's checked `[transport]` table; `None` for
    /// `kind = "local"`, where nothing crosses a process boundary.
    pub fn from_pipeline(transport: &pvla_contracts::Transport) -> Option<Self> {
        match transport {
            pvla_contracts::Transport::Local => None,
            pvla_contracts::Transport::Zenoh {
                listen,
                connect,
                config_file,
            } => Some(TransportConfig {
                kind: Backend::Zenoh,
                zenoh: ZenohConfig {
                    listen: listen.clone(),
                    connect: connect.clone(),
                    config_file: config_file.as_ref().map(|p| p.value.clone()),
                    multicast_scouting: false,
                },
                lcm: LcmConfig::default(),
            }),
            pvla_contracts::Transport::Lcm { url } => Some(TransportConfig {
                kind: Backend::Lcm,
                zenoh: ZenohConfig::default(),
                lcm: LcmConfig {
                    url: url.value.clone(),
                },
            }),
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
    fn a_pipeline_transport_maps_to_settings() {
        assert_eq!(
            TransportConfig::from_pipeline(&pvla_contracts::Transport::Local),
            None
        );
        let zenoh = pvla_contracts::Transport::Zenoh {
            listen: vec!["tcp/127.0.0.1:7447".into()],
            connect: vec!["tcp/10.0.0.2:7447".into()],
            config_file: None,
        };
        let settings = TransportConfig::from_pipeline(&zenoh).unwrap();
        assert_eq!(settings.kind, Backend::Zenoh);
        assert_eq!(settings.zenoh.listen, ["tcp/127.0.0.1:7447"]);
        assert_eq!(settings.zenoh.connect, ["tcp/10.0.0.2:7447"]);
        assert!(!settings.zenoh.multicast_scouting);
    }

    #[test]
    fn unknown_keys_are_rejected() {
        let err =
            serde_json::from_str::<TransportConfig>(r#"{"kind": "zenoh", "zenoh": {"listn": []}}"#)
                .unwrap_err();
        assert!(err.to_string().contains("listn"), "{err}");
    }
}
