//! The msgpack codec: round trips, the envelope's version and type checks,
//! and no panic on truncated or random bytes.
#![allow(clippy::unwrap_used)]

mod common;

use proptest::prelude::*;
use pvla_transport::{Message, SCHEMA_VERSION, TransportError, msgpack};
use serde::Serialize;

#[test]
fn every_sample_round_trips() {
    for message in common::samples() {
        let bytes = msgpack::encode(&message).unwrap();
        assert_eq!(
            msgpack::decode(&bytes).unwrap(),
            message,
            "{:?}",
            message.kind()
        );
    }
}

#[test]
fn a_640x480_rgbd_observation_is_compact() {
    let message: Message = common::observation(640, 480).into();
    let bytes = msgpack::encode(&message).unwrap();
    let raw = 640 * 480 * 3 + 640 * 480 * 4;
    // bin payloads: the envelope adds only field names and small values.
    assert!(
        bytes.len() > raw && bytes.len() < raw + 1024,
        "{} bytes",
        bytes.len()
    );
    assert_eq!(msgpack::decode(&bytes).unwrap(), message);
}

#[derive(Serialize)]
struct Envelope<'a, B> {
    schema: u32,
    #[serde(rename = "type")]
    kind: &'a str,
    header: Header<'a>,
    body: B,
}

#[derive(Serialize)]
struct Header<'a> {
    stamp_ns: i64,
    frame_id: &'a str,
    correlation_id: u64,
}

#[derive(Serialize)]
struct Heartbeat<'a> {
    node: &'a str,
    sequence: u64,
}

fn heartbeat_envelope(schema: u32, kind: &str) -> Vec<u8> {
    rmp_serde::to_vec_named(&Envelope {
        schema,
        kind,
        header: Header {
            stamp_ns: 1,
            frame_id: "",
            correlation_id: 0,
        },
        body: Heartbeat {
            node: "n",
            sequence: 3,
        },
    })
    .unwrap()
}

#[test]
fn a_hand_built_envelope_decodes() {
    // The README's schema, written independently of the crate's encoder.
    match msgpack::decode(&heartbeat_envelope(SCHEMA_VERSION, "heartbeat")).unwrap() {
        Message::Heartbeat(h) => assert_eq!((h.node.as_str(), h.sequence), ("n", 3)),
        other => panic!("decoded {other:?}"),
    }
}

#[test]
fn an_unknown_version_is_named() {
    let err = msgpack::decode(&heartbeat_envelope(SCHEMA_VERSION + 1, "heartbeat")).unwrap_err();
    assert!(
        matches!(err, TransportError::UnsupportedVersion { found, .. } if found == SCHEMA_VERSION + 1),
        "{err}"
    );
    assert!(err.to_string().contains(&(SCHEMA_VERSION + 1).to_string()));
}

#[test]
fn an_unknown_type_is_named() {
    let err = msgpack::decode(&heartbeat_envelope(SCHEMA_VERSION, "joystick")).unwrap_err();
    assert!(
        matches!(err, TransportError::UnknownMessageType { .. }),
        "{err}"
    );
    assert!(err.to_string().contains("`joystick`"), "{err}");
}

#[test]
fn every_truncation_of_every_sample_is_a_decode_error() {
    for message in common::samples() {
        let bytes = msgpack::encode(&message).unwrap();
        for cut in 0..bytes.len() {
            let err = msgpack::decode(&bytes[..cut]).unwrap_err();
            assert!(
                matches!(err, TransportError::Decode { .. }),
                "cut {cut}: {err}"
            );
        }
        let mut longer = bytes.clone();
        longer.push(0xc0);
        assert!(
            msgpack::decode(&longer).is_err(),
            "a trailing byte is an error"
        );
    }
}

#[test]
fn a_heatmap_of_the_wrong_size_is_rejected() {
    let mut target = common::heatmap_target();
    target.heatmap.as_mut().unwrap().data.pop();
    let bytes = msgpack::encode(&target.into()).unwrap();
    let err = msgpack::decode(&bytes).unwrap_err();
    assert!(
        err.to_string().contains("23 values, expected 4x6 = 24"),
        "{err}"
    );
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 10_000, ..ProptestConfig::default() })]

    #[test]
    fn random_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..512)) {
        // Random bytes are almost never a valid envelope; whatever they are,
        // decoding returns instead of panicking.
        let _ = msgpack::decode(&bytes);
    }

    #[test]
    fn corrupted_messages_never_panic(
        which in 0usize..8,
        flips in proptest::collection::vec((any::<prop::sample::Index>(), any::<u8>()), 1..8),
        cut in any::<prop::sample::Index>(),
    ) {
        let samples = common::samples();
        let mut bytes = msgpack::encode(&samples[which % samples.len()]).unwrap();
        for (at, value) in flips {
            let i = at.index(bytes.len());
            bytes[i] = value;
        }
        let keep = cut.index(bytes.len() + 1);
        bytes.truncate(keep);
        if let Ok(message) = msgpack::decode(&bytes) {
            // Whatever decodes must be a consistent message that re-encodes.
            prop_assert!(message.check_shapes().is_ok());
            prop_assert!(msgpack::encode(&message).is_ok());
        }
    }
}
