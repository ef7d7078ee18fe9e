use ugv_fdi::detector::*;
use ugv_fdi::dynamics::*;
use ugv_fdi::evaluate;
use ugv_fdi::sim::SimConfig;
use ugv_fdi::trajectory::*;

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let speed: f64 = args.get(1).map(|s| s.parse().unwrap()).unwrap_or(1.0);
    let mag: f64 = args.get(2).map(|s| s.parse().unwrap()).unwrap_or(0.25);
    let beta: f64 = args.get(3).map(|s| s.parse().unwrap()).unwrap_or(1.2);
    let mism: f64 = args.get(4).map(|s| s.parse().unwrap()).unwrap_or(1.1);
    let auto = args.get(5).is_some_and(|s| s == "auto");
    let paths = [
        Path::Circle { radius: 2.0, speed },
        Path::Line {
            speed,
            direction: 0.5,
        },
        Path::FigureEight { size: 2.0, speed },
    ];
    for p in paths {
        for h in [Heading::Fixed(0.0), Heading::AlongPath] {
            for fault in [None, Some(1u8), Some(2), Some(3), Some(4)] {
                let mut cfg = SimConfig::new(Trajectory::new(p, h));
                cfg.plant.friction = beta;
                cfg.duration = 40.0;
                cfg.seed = 11;
                if let Some(j) = fault {
                    cfg.faults.push(ActuatorFault::bias(j, 30.0, mag));
                }
                let mut dp = VehicleParams::default();
                dp.friction = beta * mism;
                let mut dc = DetectorConfig::default();
                dc.threshold_model.max_speed = speed.max(1.0);
                dc.threshold_model.max_yaw_rate = match (p, h) {
                    (Path::Circle { radius, .. }, Heading::AlongPath) => speed / radius,
                    (Path::FigureEight { size, .. }, Heading::AlongPath) => speed / size * 1.2,
                    _ => 0.3,
                };
                let mode = if auto {
                    FrictionMode::Auto
                } else {
                    FrictionMode::Fixed(dp.friction)
                };
                if auto {
                    dp.friction = 1.2;
                }
                let mut det = Detector::with_friction(dp, dc, mode).unwrap();
                let out = evaluate::run(cfg, &mut det);
                let v = out.verdict(fault.map(|j| (j, 30.0)), 2.0);
                let tag = match v {
                    evaluate::Verdict::Isolated { delay } => format!("ok {delay:.2}"),
                    evaluate::Verdict::Quiet => "quiet".into(),
                    other => format!("{other:?}"),
                };
                let name = format!("{p:?}");
                let name = &name[..name.find(' ').unwrap_or(name.len())];
                println!(
                    "{name:12} {:10} {fault:?}: {tag:40} armed {:6.2} maxr {:.4} th {:.4} beta {:.3}/{:.3}",
                    format!("{h:?}"),
                    out.armed_at.unwrap_or(-1.0),
                    out.max_healthy_residuals
                        .iter()
                        .cloned()
                        .fold(0.0, f64::max),
                    det.thresholds()[0],
                    out.friction_estimate.unwrap_or(-1.0),
                    out.friction_nominal
                );
            }
        }
    }
}
