//! The `.lcm` type definitions of `lcmtypes/` and their type fingerprints.
//!
//! The fingerprint is the first 8 bytes of every LCM message: a receiver
//! decodes a message only if it matches the type it expects. It is computed
//! here from the very `.lcm` files `lcm-gen` reads (embedded at build time),
//! with lcm-gen's algorithm (`lcmgen.c`): a base hash over each member's
//! name, primitive type name and dimensions, then a recursive sum over the
//! member types, rotated left by one. Tests compare the result with the
//! constants in `lcm-gen -c` output.

use std::collections::BTreeMap;
use std::sync::OnceLock;

/// The `.lcm` sources, as `(file name, text)`.
pub const LCM_SOURCES: &[(&str, &str)] = &[
    (
        "pvla_header_t.lcm",
        include_str!("../../lcmtypes/pvla_header_t.lcm"),
    ),
    (
        "pvla_apply_report_t.lcm",
        include_str!("../../lcmtypes/pvla_apply_report_t.lcm"),
    ),
    (
        "pvla_camera_model_t.lcm",
        include_str!("../../lcmtypes/pvla_camera_model_t.lcm"),
    ),
    (
        "pvla_collision_world_t.lcm",
        include_str!("../../lcmtypes/pvla_collision_world_t.lcm"),
    ),
    (
        "pvla_command_data_t.lcm",
        include_str!("../../lcmtypes/pvla_command_data_t.lcm"),
    ),
    (
        "pvla_command_t.lcm",
        include_str!("../../lcmtypes/pvla_command_t.lcm"),
    ),
    (
        "pvla_control_t.lcm",
        include_str!("../../lcmtypes/pvla_control_t.lcm"),
    ),
    (
        "pvla_description_t.lcm",
        include_str!("../../lcmtypes/pvla_description_t.lcm"),
    ),
    (
        "pvla_end_effector_deltas_t.lcm",
        include_str!("../../lcmtypes/pvla_end_effector_deltas_t.lcm"),
    ),
    (
        "pvla_episode_spec_t.lcm",
        include_str!("../../lcmtypes/pvla_episode_spec_t.lcm"),
    ),
    (
        "pvla_error_t.lcm",
        include_str!("../../lcmtypes/pvla_error_t.lcm"),
    ),
    (
        "pvla_evaluation_t.lcm",
        include_str!("../../lcmtypes/pvla_evaluation_t.lcm"),
    ),
    (
        "pvla_execute_request_t.lcm",
        include_str!("../../lcmtypes/pvla_execute_request_t.lcm"),
    ),
    (
        "pvla_execute_result_t.lcm",
        include_str!("../../lcmtypes/pvla_execute_result_t.lcm"),
    ),
    (
        "pvla_failure_t.lcm",
        include_str!("../../lcmtypes/pvla_failure_t.lcm"),
    ),
    (
        "pvla_grasp_hint_request_t.lcm",
        include_str!("../../lcmtypes/pvla_grasp_hint_request_t.lcm"),
    ),
    (
        "pvla_grasp_pose_t.lcm",
        include_str!("../../lcmtypes/pvla_grasp_pose_t.lcm"),
    ),
    (
        "pvla_grasp_t.lcm",
        include_str!("../../lcmtypes/pvla_grasp_t.lcm"),
    ),
    (
        "pvla_gripper_command_t.lcm",
        include_str!("../../lcmtypes/pvla_gripper_command_t.lcm"),
    ),
    (
        "pvla_heartbeat_t.lcm",
        include_str!("../../lcmtypes/pvla_heartbeat_t.lcm"),
    ),
    (
        "pvla_heatmap_t.lcm",
        include_str!("../../lcmtypes/pvla_heatmap_t.lcm"),
    ),
    (
        "pvla_joint_trajectory_t.lcm",
        include_str!("../../lcmtypes/pvla_joint_trajectory_t.lcm"),
    ),
    (
        "pvla_joint_velocities_t.lcm",
        include_str!("../../lcmtypes/pvla_joint_velocities_t.lcm"),
    ),
    (
        "pvla_observation_data_t.lcm",
        include_str!("../../lcmtypes/pvla_observation_data_t.lcm"),
    ),
    (
        "pvla_observation_t.lcm",
        include_str!("../../lcmtypes/pvla_observation_t.lcm"),
    ),
    (
        "pvla_pose_t.lcm",
        include_str!("../../lcmtypes/pvla_pose_t.lcm"),
    ),
    (
        "pvla_robot_state_t.lcm",
        include_str!("../../lcmtypes/pvla_robot_state_t.lcm"),
    ),
    (
        "pvla_scene_box_t.lcm",
        include_str!("../../lcmtypes/pvla_scene_box_t.lcm"),
    ),
    (
        "pvla_scene_boxes_t.lcm",
        include_str!("../../lcmtypes/pvla_scene_boxes_t.lcm"),
    ),
    (
        "pvla_slot_target_t.lcm",
        include_str!("../../lcmtypes/pvla_slot_target_t.lcm"),
    ),
    (
        "pvla_spatial_target_t.lcm",
        include_str!("../../lcmtypes/pvla_spatial_target_t.lcm"),
    ),
    (
        "pvla_transport_error_t.lcm",
        include_str!("../../lcmtypes/pvla_transport_error_t.lcm"),
    ),
];

const PRIMITIVES: [&str; 9] = [
    "int8_t", "int16_t", "int32_t", "int64_t", "byte", "float", "double", "string", "boolean",
];

/// One array dimension: a fixed size or the name of the member holding it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Dimension {
    Const(String),
    Var(String),
}

/// One member of a struct: `type name[dim]...;`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Member {
    pub name: String,
    /// A primitive name, or a fully qualified struct name (`pvla.header_t`).
    pub type_name: String,
    pub dimensions: Vec<Dimension>,
}

/// One parsed `struct`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct StructDef {
    /// Fully qualified: `pvla.header_t`.
    pub name: String,
    pub members: Vec<Member>,
}

/// Parses one `.lcm` file (package, structs and members; comments skipped).
pub fn parse(file: &str, text: &str) -> Result<Vec<StructDef>, String> {
    let tokens = tokenize(text);
    let mut pos = 0;
    let mut package = String::new();
    let mut structs = Vec::new();
    let next = |pos: &mut usize| -> Result<&str, String> {
        let t = tokens
            .get(*pos)
            .ok_or_else(|| format!("{file}: unexpected end of file"))?;
        *pos += 1;
        Ok(t.as_str())
    };
    while pos < tokens.len() {
        match next(&mut pos)? {
            "package" => {
                package = next(&mut pos)?.to_string();
                expect(file, next(&mut pos)?, ";")?;
            }
            "struct" => {
                let short = next(&mut pos)?;
                let name = qualify(&package, short);
                expect(file, next(&mut pos)?, "{")?;
                let mut members = Vec::new();
                loop {
                    let ty = next(&mut pos)?;
                    if ty == "}" {
                        break;
                    }
                    if ty == "const" {
                        return Err(format!("{file}: const members are not used by pvla types"));
                    }
                    let type_name = if PRIMITIVES.contains(&ty) {
                        ty.to_string()
                    } else {
                        qualify(&package, ty)
                    };
                    let member = next(&mut pos)?.to_string();
                    let mut dimensions = Vec::new();
                    loop {
                        match next(&mut pos)? {
                            ";" => break,
                            "[" => {
                                let size = next(&mut pos)?;
                                expect(file, next(&mut pos)?, "]")?;
                                dimensions.push(if size.bytes().all(|b| b.is_ascii_digit()) {
                                    Dimension::Const(size.to_string())
                                } else {
                                    Dimension::Var(size.to_string())
                                });
                            }
                            other => {
                                return Err(format!(
                                    "{file}: unexpected `{other}` after member `{member}`"
                                ));
                            }
                        }
                    }
                    members.push(Member {
                        name: member,
                        type_name,
                        dimensions,
                    });
                }
                structs.push(StructDef { name, members });
            }
            other => return Err(format!("{file}: unexpected `{other}` at top level")),
        }
    }
    Ok(structs)
}

fn expect(file: &str, got: &str, want: &str) -> Result<(), String> {
    if got == want {
        Ok(())
    } else {
        Err(format!("{file}: expected `{want}`, found `{got}`"))
    }
}

fn qualify(package: &str, name: &str) -> String {
    if name.contains('.') || package.is_empty() {
        name.to_string()
    } else {
        format!("{package}.{name}")
    }
}

fn tokenize(text: &str) -> Vec<String> {
    let mut tokens = Vec::new();
    let mut chars = text.chars().peekable();
    let mut word = String::new();
    while let Some(c) = chars.next() {
        if c == '/' && chars.peek() == Some(&'/') {
            for c in chars.by_ref() {
                if c == '\n' {
                    break;
                }
            }
        } else if c == '/' && chars.peek() == Some(&'*') {
            chars.next();
            let mut prev = ' ';
            for c in chars.by_ref() {
                if prev == '*' && c == '/' {
                    break;
                }
                prev = c;
            }
        } else if c.is_alphanumeric() || c == '_' || c == '.' {
            word.push(c);
            continue;
        } else if !c.is_whitespace() {
            if !word.is_empty() {
                tokens.push(std::mem::take(&mut word));
            }
            tokens.push(c.to_string());
            continue;
        }
        if !word.is_empty() {
            tokens.push(std::mem::take(&mut word));
        }
    }
    if !word.is_empty() {
        tokens.push(word);
    }
    tokens
}

fn hash_update(v: i64, c: i8) -> i64 {
    (v.wrapping_shl(8) ^ (v >> 55)).wrapping_add(i64::from(c))
}

fn hash_string(mut v: i64, s: &str) -> i64 {
    v = hash_update(v, s.len() as i8);
    for b in s.bytes() {
        v = hash_update(v, b as i8);
    }
    v
}

/// lcm-gen's per-struct base hash (the constant in generated code).
pub fn base_hash(def: &StructDef) -> u64 {
    let mut v: i64 = 0x12345678;
    for m in &def.members {
        v = hash_string(v, &m.name);
        if PRIMITIVES.contains(&m.type_name.as_str()) {
            v = hash_string(v, &m.type_name);
        }
        v = hash_update(v, m.dimensions.len() as i8);
        for d in &m.dimensions {
            let (mode, size) = match d {
                Dimension::Const(s) => (0, s),
                Dimension::Var(s) => (1, s),
            };
            v = hash_update(v, mode);
            v = hash_string(v, size);
        }
    }
    v as u64
}

/// Every pvla struct, by fully qualified name.
pub fn definitions() -> &'static BTreeMap<String, StructDef> {
    static DEFS: OnceLock<BTreeMap<String, StructDef>> = OnceLock::new();
    DEFS.get_or_init(|| {
        let mut defs = BTreeMap::new();
        for (file, text) in LCM_SOURCES {
            // The sources are part of this crate and parsed by a test; a
            // parse failure here is a build defect, not bad input.
            for def in parse(file, text).unwrap_or_else(|e| panic!("bundled lcm type: {e}")) {
                defs.insert(def.name.clone(), def);
            }
        }
        defs
    })
}

fn recursive_hash(name: &str, parents: &mut Vec<String>) -> Result<u64, String> {
    if parents.iter().any(|p| p == name) {
        return Ok(0);
    }
    let def = definitions()
        .get(name)
        .ok_or_else(|| format!("unknown lcm type `{name}`"))?;
    parents.push(name.to_string());
    let mut hash = base_hash(def);
    for m in &def.members {
        if !PRIMITIVES.contains(&m.type_name.as_str()) {
            hash = hash.wrapping_add(recursive_hash(&m.type_name, parents)?);
        }
    }
    parents.pop();
    Ok(hash.rotate_left(1))
}

/// The fingerprint of the struct `name` (fully qualified), as lcm-gen
/// computes it and as it is written, big-endian, at the start of a message.
pub fn fingerprint(name: &str) -> Result<u64, String> {
    recursive_hash(name, &mut Vec::new())
}
