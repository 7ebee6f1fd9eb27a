use pvla_widowx_sim::{camera::Camera, episode::Episode, imaging, render::Lighting, tasks::Task};
fn main() {
    for task in Task::ALL {
        let e = Episode::new(task, task.canonical_layout(0).unwrap()).unwrap();
        let t = std::time::Instant::now();
        let f = e.render(&Camera::simpler_env(), &Lighting::default());
        eprintln!("{} render {:?}", task.key(), t.elapsed());
        imaging::save_rgb(&f, std::path::Path::new(&format!("/tmp/{}.png", task.key()))).unwrap();
        imaging::save_depth_visualisation(&f, std::path::Path::new(&format!("/tmp/{}_depth.png", task.key()))).unwrap();
    }
}
