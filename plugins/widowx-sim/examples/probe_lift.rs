// Scratch probe (not committed): oracle targets passed through the image:
// project, quantize to a heatmap grid, lift with the observed depth.
use pvla_contracts::EpisodeSpec;
use pvla_widowx_sim::executor::{SimConfig, WidowXSim};
use pvla_widowx_sim::oracle::ground_truth;
use pvla_widowx_sim::tasks::Task;
fn main() {
    let args: Vec<String> = std::env::args().collect();
    let (gh, gw): (f64, f64) = (args[1].parse().unwrap(), args[2].parse().unwrap());
    let offset_px: f64 = args.get(3).map(|s| s.parse().unwrap()).unwrap_or(0.0);
    let mut sim = WidowXSim::new(SimConfig {
        width: 640,
        height: 480,
    })
    .unwrap();
    for key in [
        "spoon_on_towel",
        "carrot_on_plate",
        "stack_cube",
        "eggplant_in_basket",
    ] {
        let task = Task::from_key(key).unwrap();
        let mut ok = 0;
        let mut fails = Vec::new();
        for e in 0..24u32 {
            let obs = sim
                .start(&EpisodeSpec {
                    task: key.into(),
                    episode: e,
                    seed: None,
                })
                .unwrap();
            let _ = task;
            let mut t = ground_truth(sim.episode().unwrap());
            let cam = *sim.camera();
            let n = cam.project_normalized(t.pick).unwrap();
            let x = (n[0] * (gw - 1.0)).round() / (gw - 1.0);
            let y = (n[1] * (gh - 1.0)).round() / (gh - 1.0);
            let u = (x * 639.0 + offset_px).round();
            let v = (y * 479.0).round();
            let d = obs.depth.as_ref().unwrap();
            let z = d.data[(v as usize) * 640 + u as usize] as f64;
            // depth image is optical z? assume so
            t.pick = cam.back_project(u, v, z);
            let r = sim.run(&t).unwrap();
            if r.outcome.success {
                ok += 1
            } else {
                fails.push((e, r.outcome.failure.map(|f| format!("{:?}", f.stage))))
            }
        }
        println!("{key}: {ok}/24 {:?}", fails);
    }
}
