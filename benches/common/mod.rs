//! Set-up more than one bench needs: the reachability executor served by
//! `ExecutorServer` over Zenoh on loopback, in this process (two sessions,
//! TCP 127.0.0.1, multicast scouting off), and its `RemoteExecutor`.

use std::sync::Arc;
use std::time::Duration;

use pointing_vla::execution::{ExecutionError, FromConfig};
use pointing_vla::remote::{BlockingTransport, ExecutorServer, RemoteExecutor};
use pvla_example_reachability::ReachabilityExecutor;
use pvla_test_support::{free_endpoint, zenoh_loopback};

/// The remote executor, and what must outlive it: the server and both
/// sessions (dropped in this order).
pub struct ServedReachability {
    pub remote: RemoteExecutor,
    _server: ExecutorServer,
    _server_transport: BlockingTransport,
    _client: Arc<BlockingTransport>,
}

impl ServedReachability {
    /// Serves a `ReachabilityExecutor` of `config` on `key` and connects to it.
    pub fn start(config: &serde_json::Value, key: &str) -> ServedReachability {
        let endpoint = free_endpoint();
        let server_transport =
            BlockingTransport::open(&zenoh_loopback(vec![endpoint.clone()], vec![])).unwrap();
        let server = ExecutorServer::serve(
            &server_transport,
            key,
            Box::new(ReachabilityExecutor::from_config(config).unwrap()),
        )
        .unwrap();
        let client =
            Arc::new(BlockingTransport::open(&zenoh_loopback(vec![], vec![endpoint])).unwrap());
        // The server's services reach the client's routing table shortly
        // after the sessions connect.
        let remote = (0..400)
            .find_map(|_| {
                match RemoteExecutor::connect(client.clone(), key, Duration::from_secs(2)) {
                    Ok(remote) => Some(remote),
                    Err(ExecutionError::Unreachable { .. }) => {
                        std::thread::sleep(Duration::from_millis(25));
                        None
                    }
                    Err(other) => panic!("connect to {key}: {other}"),
                }
            })
            .expect("the in-process server becomes reachable");
        ServedReachability {
            remote,
            _server: server,
            _server_transport: server_transport,
            _client: client,
        }
    }
}
