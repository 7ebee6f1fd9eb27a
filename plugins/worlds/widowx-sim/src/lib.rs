//! A simulated WidowX 250s on the SimplerEnv Bridge tasks.
//!
//! The crate is the embedded default world (`widowx-sim`: observations in,
//! commands out, its own success check; it makes no decision) and the
//! ground truth of the heads' training data (written by `pvla-datagen`,
//! which adds the planner this crate does not depend on):
//! - [`tasks`]: the four tasks, their instructions, step limits and 24
//!   canonical layouts (with the SimplerEnv world -> `base_link` conversion);
//! - [`objects`] and [`mesh`]: the objects with real dimensions, as meshes;
//! - [`physics`]: rapier3d scene with a kinematic arm following planned joint
//!   trajectories and kinematic finger pads closing by position, dynamic objects;
//! - [`render`] and [`camera`]: a software rasterizer from the SimplerEnv
//!   third-view camera giving RGB, depth and instance / part ids;
//! - [`success`]: the Bridge success checks;
//! - [`world`]: the `widowx-sim` world, built in and, as this crate's cdylib
//!   (`libpvla_widowx_sim.so`), a C ABI world plugin;
//! - [`oracle`]: ground-truth targets, as the lines of a targets file for
//!   `pvla run --targets` (`pvla sim oracle`).

pub mod arm;
pub mod camera;
pub mod episode;
pub mod imaging;
pub mod language;
pub mod mesh;
pub mod objects;
pub mod oracle;
pub mod physics;
pub mod render;
pub mod success;
pub mod tasks;
pub mod world;

/// Errors of the simulator.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    #[error("unknown task `{task}` (known: {known})")]
    UnknownTask { task: String, known: String },
    #[error("episode {episode} of task `{task}` is out of range (0..{count})")]
    EpisodeOutOfRange {
        task: String,
        episode: u32,
        count: u32,
    },
    #[error("invalid argument: {0}")]
    InvalidArgument(String),
    #[error("{path}: {message}")]
    Io { path: String, message: String },
    #[error(transparent)]
    Dataset(#[from] pvla_dataset::DatasetError),
}
