//! Every table's error messages name the table they are about, so a reader
//! of `pvla check`'s output knows where to look without the caret.
#![allow(clippy::unwrap_used)]

mod common;

const EXPLICIT_CAMERA: &str = "[camera]\nwidth = 640\nheight = 480\nfx = 600\nfy = 600\n\
                               cx = 320\ncy = 240\n[camera.depth]\npolicy = \"exact\"\n";

fn message_of(child: &str) -> String {
    common::load_child(child)
        .expect_err("the case is refused")
        .to_string()
}

#[test]
fn every_message_names_its_table() {
    let lcm = "[transport]\nkind = \"lcm\"\n[transport.lcm]\nurl = \"memq://\"\n";
    let cases: Vec<(&str, String)> =
        vec![
        ("[backbone]", "[backbone]\nweights = \"w\"\n".into()),
        ("[heads.place]", "[heads.place]\nqueries = 0\n".into()),
        ("[heads.pick]", "[heads.pick]\nheatmap = [1, 64]\n".into()),
        ("[heads.pick]", "[heads.pick]\nkind = \"pointer\"\n".into()),
        ("[contract]", "[contract]\ntask_fields = [\"goal\"]\n".into()),
        (
            "[contract.slots.pick]",
            "[contract.slots.pick]\nlift = \"centroid\"\n".into(),
        ),
        (
            "[contract.slots.pick]",
            "[contract.slots.pick]\ntemplate = \"the {sauce}\"\n".into(),
        ),
        (
            "[contract.slots.pick]",
            "[contract.slots.pick]\nconsumes = \"pose\"\n".into(),
        ),
        ("[contract.slots]", "[contract.slots.place]\norder = 0\n".into()),
        ("[camera]", "[camera]\npreset = \"kinect\"\n".into()),
        ("[camera]", "[camera]\nfx = 600.0\n".into()),
        ("[camera]", EXPLICIT_CAMERA.replace("fx = 600", "fx = -1")),
        ("[camera]", EXPLICIT_CAMERA.replace("cx = 320", "cx = 3200")),
        (
            "[camera.robot_from_camera]",
            format!(
                "{EXPLICIT_CAMERA}[camera.robot_from_camera]\ntranslation = [0, 0, 0]\n\
                 rotation_xyzw = [0, 0, 0, 2]\n"
            ),
        ),
        ("[camera.depth]", "[camera.depth]\nk = 4\n".into()),
        (
            "[camera.depth]",
            "[camera.depth]\npolicy = \"nearest\"\n".into(),
        ),
        (
            "[camera.depth]",
            "[camera.depth]\nmin_m = 2.0\nmax_m = 1.0\n".into(),
        ),
        ("[world]", "[world]\nconfig = { a = 1 }\n".into()),
        (
            "[world]",
            "[world]\nplugin = \"w.so\"\nsha256 = \"abc\"\n".into(),
        ),
        ("[world]", "[world]\nbuiltin = \"widowx-sim\"\nbogus = 1\n".into()),
        ("[executor]", "[executor]\nbogus = 1\n".into()),
        ("[executor]", "[executor]\ncollision = \"lidar\"\n".into()),
        ("[executor]", "[executor]\nmax_calls = 0\n".into()),
        ("[executor]", "[executor]\ntimeout_ms = 5\n".into()),
        ("[executor]", "[executor]\nconfig = 3\n".into()),
        ("[executor]", "[executor.config]\nx = nan\n".into()),
        (
            "[executor]",
            format!("[executor]\nremote = \"executors/sim\"\n{lcm}"),
        ),
        ("[grasp]", "[grasp]\nmax_openin_m = 0.08\n".into()),
        ("[grasp]", "[grasp]\ngrasp_height_fraction = 1.5\n".into()),
        ("[grasp]", "[grasp]\nrelease_over = \"centroid\"\n".into()),
        ("[transport]", "[transport]\nkind = \"ros\"\n".into()),
        (
            "[transport.zenoh]",
            "[transport]\nkind = \"zenoh\"\n[transport.zenoh]\nconnect = [\"127.0.0.1:7447\"]\n"
                .into(),
        ),
        (
            "[transport.lcm]",
            "[transport]\nkind = \"lcm\"\n[transport.lcm]\nurl = \"239.255.76.67:7667\"\n".into(),
        ),
        ("[run]", "[run]\nepisodes = 0\n".into()),
        ("[run]", "[run]\ntasks = [\"a\", \"\"]\n".into()),
        ("[run]", "[run]\nseed = -1\n".into()),
        ("[run]", "[run]\nsuite = \" \"\n".into()),
    ];
    let mut unnamed = Vec::new();
    for (table, child) in &cases {
        let message = message_of(child);
        if !message.contains(table) || message.contains("{what}") {
            unnamed.push(format!("{table}: {message}"));
        }
    }
    assert!(
        unnamed.is_empty(),
        "messages that do not name their table:\n{}",
        unnamed.join("\n")
    );
}

#[test]
fn an_unknown_executor_key_names_executor() {
    let message = message_of("[executor]\nbogus = 1\n");
    assert_eq!(message, "unknown key `bogus` in [executor]");
}
