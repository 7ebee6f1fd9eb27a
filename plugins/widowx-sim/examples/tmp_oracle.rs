use pvla_widowx_sim::{oracle, tasks::Task};
fn main() {
    let args: Vec<String> = std::env::args().collect();
    let task = Task::from_key(&args[1]).unwrap();
    let n: u32 = args[2].parse().unwrap();
    for e in oracle::run_task(task, 0..n).unwrap() {
        eprintln!("{} {} success {} {:?} plan {:.3}s exec {:.3}s", task.key(), e.episode, e.report.outcome.success, e.report.outcome.failure, e.report.outcome.timings.planning_s, e.report.outcome.timings.execution_s);
    }
}
