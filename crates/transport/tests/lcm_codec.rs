//! The LCM codec against lcm-gen itself: fingerprints equal to the ones in
//! `lcm-gen -c` output, and encodings byte-identical to what the generated C
//! code writes (it decodes our bytes, checking the fingerprint, and
//! re-encodes them). Plus no panic on random or truncated bytes.
#![allow(clippy::unwrap_used)]
#![cfg(feature = "lcm")]

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;

use proptest::prelude::*;
use pvla_interface::{Command as WorldCommand, EpisodeSpec};
use pvla_transport::lcm::codec::{self, Payload};
use pvla_transport::lcm::schema;
use pvla_transport::{
    CommandMsg, EpisodeSpecMsg, ErrorKind, ErrorMsg, Message, MessageKind, TransportError,
};

fn lcmtypes() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("lcmtypes")
}

fn lcm_files() -> Vec<PathBuf> {
    let mut files: Vec<_> = std::fs::read_dir(lcmtypes())
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "lcm"))
        .collect();
    files.sort();
    files
}

fn have(tool: &str, arg: &str) -> bool {
    Command::new(tool).arg(arg).output().is_ok()
}

/// `lcm-gen -c` output for every bundled type, in a fresh directory.
fn generate_c(dir: &Path) {
    let status = Command::new("lcm-gen")
        .args(["-c", "--c-cpath"])
        .arg(dir)
        .arg("--c-hpath")
        .arg(dir)
        .args(lcm_files())
        .status()
        .unwrap();
    assert!(status.success(), "lcm-gen -c failed");
}

fn c_name(lcm_type: &str) -> String {
    lcm_type.replace('.', "_")
}

#[test]
fn every_bundled_file_is_embedded_and_parses() {
    let embedded: Vec<&str> = schema::LCM_SOURCES.iter().map(|(f, _)| *f).collect();
    for file in lcm_files() {
        let name = file.file_name().unwrap().to_str().unwrap().to_string();
        assert!(
            embedded.contains(&name.as_str()),
            "{name} is not in LCM_SOURCES"
        );
    }
    for (file, text) in schema::LCM_SOURCES {
        assert_eq!(schema::parse(file, text).unwrap().len(), 1, "{file}");
    }
    for name in schema::definitions().keys() {
        schema::fingerprint(name).unwrap();
    }
}

#[test]
fn base_hashes_equal_the_constants_lcm_gen_writes() {
    if !common::require("lcm-gen", have("lcm-gen", "--version")) {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    generate_c(dir.path());
    for (name, def) in schema::definitions() {
        let c = std::fs::read_to_string(dir.path().join(format!("{}.c", c_name(name)))).unwrap();
        let marker = "uint64_t hash = (uint64_t)0x";
        let at = c
            .find(marker)
            .unwrap_or_else(|| panic!("no hash constant for {name}"));
        let hex: String = c[at + marker.len()..]
            .chars()
            .take_while(|c| c.is_ascii_hexdigit())
            .collect();
        let expected = u64::from_str_radix(&hex, 16).unwrap();
        assert_eq!(
            schema::base_hash(def),
            expected,
            "{name}: ours {:#x}, lcm-gen {expected:#x}",
            schema::base_hash(def)
        );
    }
}

/// Builds a C program from lcm-gen output that prints every fingerprint
/// (`hash`) or decodes a file and re-encodes it to stdout (`<type> <file>`).
fn build_c_roundtrip(dir: &Path) -> PathBuf {
    generate_c(dir);
    let mut main = String::from("#include <stdio.h>\n#include <stdlib.h>\n#include <string.h>\n");
    let names: Vec<String> = schema::definitions().keys().map(|n| c_name(n)).collect();
    for n in &names {
        main += &format!("#include \"{n}.h\"\n");
    }
    main += "int main(int argc, char **argv) {\n";
    main += "  if (argc == 2 && !strcmp(argv[1], \"hash\")) {\n";
    for n in &names {
        main += &format!("    printf(\"{n} %llx\\n\", (unsigned long long)__{n}_get_hash());\n");
    }
    main += "    return 0;\n  }\n";
    main += "  FILE *f = fopen(argv[2], \"rb\"); static char buf[1 << 24]; int len = fread(buf, 1, sizeof buf, f); fclose(f);\n";
    for n in &names {
        main += &format!(
            "  if (!strcmp(argv[1], \"{n}\")) {{ {n} m; if ({n}_decode(buf, 0, len, &m) != len) {{ fprintf(stderr, \"decode failed\\n\"); return 2; }}\n\
             \x20   int size = {n}_encoded_size(&m); char *out = malloc(size); if ({n}_encode(out, 0, size, &m) != size) return 3;\n\
             \x20   fwrite(out, 1, size, stdout); {n}_decode_cleanup(&m); return 0; }}\n"
        );
    }
    main += "  return 1;\n}\n";
    std::fs::write(dir.join("main.c"), main).unwrap();
    let flags = Command::new("pkg-config")
        .args(["--cflags", "--libs", "lcm"])
        .output()
        .unwrap();
    assert!(flags.status.success(), "pkg-config lcm");
    let flags = String::from_utf8(flags.stdout).unwrap();
    let exe = dir.join("roundtrip");
    let mut cc = Command::new("cc");
    cc.arg("-O1").arg("-o").arg(&exe).arg(dir.join("main.c"));
    for n in &names {
        cc.arg(dir.join(format!("{n}.c")));
    }
    cc.args(flags.split_whitespace());
    let out = cc.output().unwrap();
    assert!(
        out.status.success(),
        "cc: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    exe
}

#[test]
fn fingerprints_and_encodings_are_those_of_lcm_gen_c_code() {
    if !common::require(
        "lcm-gen, cc and liblcm-dev",
        have("lcm-gen", "--version") && have("cc", "--version"),
    ) {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let exe = build_c_roundtrip(dir.path());

    let out = Command::new(&exe).arg("hash").output().unwrap();
    let text = String::from_utf8(out.stdout).unwrap();
    let mut compared = 0;
    for line in text.lines() {
        let (name, hex) = line.split_once(' ').unwrap();
        let ours = schema::fingerprint(&name.replacen('_', ".", 1)).unwrap();
        assert_eq!(ours, u64::from_str_radix(hex, 16).unwrap(), "{name}");
        compared += 1;
    }
    assert_eq!(compared, schema::definitions().len());

    let mut messages = common::samples();
    messages.push(common::observation(64, 48).into());
    // The absent variants of the optionals that the samples carry.
    let mut request = common::execute_request();
    request.request.step = 3;
    request.request.observation = None;
    request.request.collision = pvla_interface::CollisionWorld::empty();
    request.request.robot.end_effector = None;
    for t in &mut request.request.targets {
        t.grasp = None;
    }
    messages.push(request.into());
    for message in messages {
        let bytes = codec::encode(&message).unwrap();
        let input = dir.path().join("in.bin");
        std::fs::write(&input, &bytes).unwrap();
        let ty = c_name(codec::lcm_type(message.kind()));
        let out = Command::new(&exe).arg(&ty).arg(&input).output().unwrap();
        assert!(
            out.status.success(),
            "{ty}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        assert_eq!(out.stdout, bytes, "{ty}: lcm-gen C re-encodes differently");
        assert_eq!(codec::decode(&bytes).unwrap(), Payload::Message(message));
    }
}

#[test]
fn every_truncation_is_a_decode_error() {
    for message in common::samples() {
        let bytes = codec::encode(&message).unwrap();
        for cut in 0..bytes.len() {
            let err = codec::decode(&bytes[..cut]).unwrap_err();
            assert!(
                matches!(
                    err,
                    TransportError::Decode { .. } | TransportError::UnknownMessageType { .. }
                ),
                "cut {cut}: {err}"
            );
        }
    }
}

#[test]
fn an_unknown_fingerprint_and_a_newer_schema_are_named() {
    let mut bytes = codec::encode(&common::heartbeat().into()).unwrap();
    bytes[8..12].copy_from_slice(&99i32.to_be_bytes());
    let err = codec::decode(&bytes).unwrap_err();
    assert!(
        matches!(err, TransportError::UnsupportedVersion { found: 99, .. }),
        "{err}"
    );
    bytes[0] ^= 0xff;
    let err = codec::decode(&bytes).unwrap_err();
    assert!(
        matches!(err, TransportError::UnknownMessageType { .. }),
        "{err}"
    );
    assert!(err.to_string().contains("pvla.heartbeat_t"), "{err}");
}

#[test]
fn ragged_rows_and_nul_strings_are_refused_by_the_encoder() {
    let mut result = common::execute_result();
    let WorldCommand::JointTrajectory(t) = &mut result.step.commands[0] else {
        panic!("the first sample command is a joint trajectory")
    };
    t.positions[1].push(9.0);
    let err = codec::encode(&result.into()).unwrap_err();
    assert!(
        err.to_string().contains(
            "commands[0].joint_trajectory.positions[1] has 3 values but there are 2 joint names"
        ),
        "{err}"
    );
    let mut result = common::execute_result();
    let WorldCommand::JointVelocities(v) = &mut result.step.commands[4] else {
        panic!("the fifth sample command is joint velocities")
    };
    v.gripper.pop();
    let err = codec::encode(&result.into()).unwrap_err();
    assert!(
        err.to_string()
            .contains("2 velocity rows but 1 gripper values"),
        "{err}"
    );
    let mut beat = common::heartbeat();
    beat.node = "a\0b".into();
    assert!(
        codec::encode(&beat.into())
            .unwrap_err()
            .to_string()
            .contains("NUL")
    );
    let mut spec = EpisodeSpecMsg {
        header: common::header("", 1),
        episode: EpisodeSpec {
            task: "t".into(),
            episode: u32::MAX,
            seed: None,
        },
    };
    let err = codec::encode(&spec.clone().into()).unwrap_err();
    assert!(
        err.to_string().contains("does not fit LCM's int32"),
        "{err}"
    );
    spec.episode.episode = 3;
    spec.episode.seed = Some(u64::MAX);
    let message: Message = spec.into();
    assert_eq!(
        codec::decode(&codec::encode(&message).unwrap()).unwrap(),
        Payload::Message(message),
        "a full u64 seed travels as int64 bits"
    );
}

#[test]
fn every_message_type_has_its_own_fingerprint() {
    let mut types: Vec<&str> = MessageKind::ALL.map(codec::lcm_type).to_vec();
    types.push(codec::TRANSPORT_ERROR_TYPE);
    let mut seen = std::collections::BTreeMap::new();
    for t in types {
        let f = schema::fingerprint(t).unwrap();
        if let Some(other) = seen.insert(f, t) {
            panic!("{t} and {other} share fingerprint {f:#x}");
        }
    }
    // Every kind has a sample, so the tests below cover every type.
    let kinds: std::collections::BTreeSet<&str> = common::samples()
        .iter()
        .map(|m| m.kind().as_str())
        .collect();
    assert_eq!(kinds.len(), MessageKind::ALL.len());
}

#[test]
fn the_transport_error_reply_round_trips() {
    let head = common::header("", 5);
    let bytes = codec::encode_error(&head, "handler failed").unwrap();
    assert_eq!(
        codec::decode(&bytes).unwrap(),
        Payload::Error {
            header: head,
            message: "handler failed".into()
        }
    );
}

#[test]
fn malformed_unions_and_codes_are_named() {
    // A gripper command: flip its kind code to joint_trajectory.
    let message: Message = CommandMsg {
        header: common::header("", 1),
        command: common::commands()[1].clone(),
    }
    .into();
    let mut bytes = codec::encode(&message).unwrap();
    let header_len = 8 + 4 + 8 + 5 + 8;
    assert_eq!(bytes[header_len], 1, "gripper kind code");
    bytes[header_len] = 0;
    let err = codec::decode(&bytes).unwrap_err().to_string();
    assert!(
        err.contains("command.num_joint_trajectory is 0 in a command of kind joint_trajectory"),
        "{err}"
    );
    bytes[header_len] = 9;
    let err = codec::decode(&bytes).unwrap_err().to_string();
    assert!(
        err.contains("command.kind is 9, none of 0 (joint_trajectory)"),
        "{err}"
    );
    let message: Message = ErrorMsg {
        header: common::header("", 1),
        kind: ErrorKind::Internal,
        message: "x".into(),
    }
    .into();
    let mut bytes = codec::encode(&message).unwrap();
    bytes[header_len] = 0xff;
    let err = codec::decode(&bytes).unwrap_err().to_string();
    assert!(
        err.contains("kind is -1, none of 0 (invalid_request)"),
        "{err}"
    );
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 10_000, ..ProptestConfig::default() })]

    #[test]
    fn random_bytes_after_a_real_fingerprint_never_panic(
        which in 0usize..64,
        tail in proptest::collection::vec(any::<u8>(), 0..256),
    ) {
        let samples = common::samples();
        let mut bytes = codec::encode(&samples[which % samples.len()]).unwrap();
        bytes.truncate(8);
        bytes.extend_from_slice(&tail);
        let _ = codec::decode(&bytes);
    }

    #[test]
    fn corrupted_messages_never_panic(
        which in 0usize..64,
        flips in proptest::collection::vec((any::<prop::sample::Index>(), any::<u8>()), 1..8),
        cut in any::<prop::sample::Index>(),
    ) {
        let samples = common::samples();
        let mut bytes = codec::encode(&samples[which % samples.len()]).unwrap();
        for (at, value) in flips {
            let i = at.index(bytes.len());
            bytes[i] = value;
        }
        bytes.truncate(cut.index(bytes.len() + 1));
        if let Ok(Payload::Message(m)) = codec::decode(&bytes) {
            prop_assert!(m.check_shapes().is_ok());
        }
    }
}
