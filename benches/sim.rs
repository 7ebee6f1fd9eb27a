//! WidowX simulator throughput: physics steps per second and render time per
//! 640x480 frame (criterion).
#![allow(clippy::unwrap_used)]

use criterion::{Criterion, criterion_group, criterion_main};
use pvla_widowx_sim::camera::simpler_camera;
use pvla_widowx_sim::episode::Episode;
use pvla_widowx_sim::render::Lighting;
use pvla_widowx_sim::tasks::Task;

fn physics(c: &mut Criterion) {
    let mut group = c.benchmark_group("sim_physics");
    for task in [Task::StackCube, Task::EggplantInBasket] {
        let mut episode =
            Episode::new(task.assignment(), task.canonical_layout(0).unwrap()).unwrap();
        group.bench_function(format!("{}_100_steps", task.key()), |b| {
            b.iter(|| {
                for _ in 0..100 {
                    episode.step();
                }
            })
        });
    }
    group.finish();
}

fn render(c: &mut Criterion) {
    let mut group = c.benchmark_group("sim_render");
    let camera = simpler_camera(640, 480).unwrap();
    for task in Task::ALL {
        let episode = Episode::new(task.assignment(), task.canonical_layout(0).unwrap()).unwrap();
        group.bench_function(format!("{}_640x480", task.key()), |b| {
            b.iter(|| episode.render(&camera, &Lighting::default()))
        });
    }
    group.finish();
}

criterion_group!(benches, physics, render);
criterion_main!(benches);
