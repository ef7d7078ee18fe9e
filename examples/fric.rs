use ugv_fdi::detector::*;
use ugv_fdi::dynamics::*;
use ugv_fdi::evaluate;
use ugv_fdi::sim::SimConfig;
use ugv_fdi::trajectory::*;
fn main() {
    for (p, h) in [
        (
            Path::Circle {
                radius: 2.0,
                speed: 1.0,
            },
            Heading::Fixed(0.0),
        ),
        (
            Path::Line {
                speed: 1.0,
                direction: 0.5,
            },
            Heading::Fixed(0.0),
        ),
        (
            Path::Circle {
                radius: 2.0,
                speed: 1.0,
            },
            Heading::AlongPath,
        ),
    ] {
        for beta in [0.5, 2.0] {
            let mut cfg = SimConfig::new(Trajectory::new(p, h));
            cfg.plant.friction = beta;
            cfg.duration = 30.0;
            let mut det = Detector::with_friction(
                VehicleParams::default(),
                DetectorConfig::default(),
                FrictionMode::Auto,
            )
            .unwrap();
            let mut k = 0;
            let out = evaluate::run_with(cfg, &mut det, |r, _s, d| {
                k += 1;
                if k % 300 == 0 {
                    println!(
                        "  t {:.1} est {:?} conv {:?} armed {} res {:.4?} th {:.4}",
                        r.sample.t,
                        d.friction_estimate(),
                        d.friction_std_error(),
                        d.is_armed(),
                        d.residuals(),
                        d.thresholds()[0]
                    );
                }
            });
            println!(
                "{p:?} {h:?} beta {beta}: est {:?} armed {:?}",
                out.friction_estimate, out.armed_at
            );
        }
    }
}
