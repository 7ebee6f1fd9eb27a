//! The sidecar's calls without the LIBERO venv: `tests/sidecar_calls.py`
//! drives `sidecar.py`'s `Server` over a fake world with fake queries, and
//! `plugins/sidecar/test_pvla_sidecar.py` the shared sidecar module
//! (plain python3 with msgpack and numpy). Skipped loudly without them;
//! mandatory under CI=true. The real world: `check.sh`.
#![allow(clippy::unwrap_used)]

use std::path::Path;
use std::process::{Command, Stdio};

const INSTALL: &str = "python3 -m pip install msgpack==1.2.4 numpy";

fn unittest(test: &str, file: &Path) {
    let ready = Command::new("python3")
        .args(["-c", "import msgpack, numpy"])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success());
    if !ready {
        assert!(
            !std::env::var("CI").is_ok_and(|v| v == "true"),
            "{test} is mandatory under CI=true, and python3 cannot import msgpack, numpy: {INSTALL}"
        );
        eprintln!(
            "\n!!!!!!!! SKIPPED {test}: python3 cannot import msgpack, numpy ({INSTALL}) !!!!!!!!\n"
        );
        return;
    }
    // Run as a script (each ends in `unittest.main()`): `-m unittest` takes
    // module names or plain paths, not paths through `..`.
    let out = Command::new("python3")
        .arg(file)
        .arg("-v")
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}:\n{}",
        file.display(),
        String::from_utf8_lossy(&out.stderr)
    );
}

#[test]
fn the_sidecar_answers_every_call_of_the_world_protocol() {
    let file = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/sidecar_calls.py");
    unittest(
        "the_sidecar_answers_every_call_of_the_world_protocol",
        &file,
    );
}

#[test]
fn the_shared_sidecar_module_decodes_replies_and_builds() {
    let file = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../sidecar/test_pvla_sidecar.py");
    unittest(
        "the_shared_sidecar_module_decodes_replies_and_builds",
        &file,
    );
}
