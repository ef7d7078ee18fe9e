//! Writes a simulated sample log (CSV, the format `ugv-fdi detect` reads) to stdout: a circle at
//! 1 m/s with heading along the path, actuator 3 failing with a 0.3 N·m bias at 50 s.
//! `cargo run --release --example make_log -- [FAULT_ACTUATOR|none] [SEED] > run.csv`

use ugv_fdi::dynamics::{ActuatorFault, TorqueMeaning};
use ugv_fdi::samplelog;
use ugv_fdi::sim::trajectory::Trajectory;
use ugv_fdi::sim::{SimConfig, Simulator};

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let fault = args.get(1).map(String::as_str).unwrap_or("3");
    let seed = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(1);
    let mut cfg = SimConfig::new(Trajectory::turning_circle(2.0, 1.0));
    cfg.duration = 80.0;
    cfg.seed = seed;
    if let Ok(j) = fault.parse::<u8>() {
        cfg.faults.push(ActuatorFault::bias(j, 50.0, 0.3));
    }
    let stdout = std::io::stdout();
    samplelog::write_csv(
        stdout.lock(),
        Simulator::new(cfg).map(|r| r.sample),
        TorqueMeaning::Point,
    )
    .unwrap();
}
